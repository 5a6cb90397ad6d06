//! The per-car RL reward (our proposal; GCBF+ has no goal term).
//!
//! `r = -w_n |u - u_ref|^2 + w_p (d_t - d_{t+1}) + w_reach [first reach] - w_c [collision] - w_t`
//! for a car still driving; a car that has stopped at its goal gets 0.

use super::config::RewardConfig;

/// Names of the reward terms, in the order of [`RewardTerms::values`].
pub const TERM_NAMES: [&str; 5] = ["nominal", "progress", "reach", "collision", "time"];

/// The signed contributions of each term to one car's reward.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardTerms {
    /// `-w_n |u - u_ref|^2`.
    pub nominal: f32,
    /// `w_p (d_t - d_{t+1})`.
    pub progress: f32,
    /// `+w_reach` on the first step within reach.
    pub reach: f32,
    /// `-w_c` on a step in collision.
    pub collision: f32,
    /// `-w_t`.
    pub time: f32,
}

impl RewardTerms {
    /// Terms in [`TERM_NAMES`] order.
    pub fn values(&self) -> [f32; 5] {
        [self.nominal, self.progress, self.reach, self.collision, self.time]
    }

    /// The reward.
    pub fn total(&self) -> f32 {
        self.values().iter().sum()
    }
}

/// What happened to one driving car in one step.
#[derive(Clone, Copy, Debug)]
pub struct CarStep {
    /// Applied (clipped) control.
    pub u: [f32; 2],
    /// Clipped nominal control at the pre-step state.
    pub u_ref: [f32; 2],
    /// Distance to goal before the step.
    pub d_before: f32,
    /// Distance to goal after the step.
    pub d_after: f32,
    /// First time within reach.
    pub first_reach: bool,
    /// In collision after the step.
    pub collided: bool,
}

/// The reward terms of one driving car.
pub fn car_reward(w: &RewardConfig, s: &CarStep) -> RewardTerms {
    let du = [s.u[0] - s.u_ref[0], s.u[1] - s.u_ref[1]];
    RewardTerms {
        nominal: -w.nominal * (du[0] * du[0] + du[1] * du[1]),
        progress: w.progress * (s.d_before - s.d_after),
        reach: if s.first_reach { w.reach } else { 0.0 },
        collision: if s.collided { -w.collision } else { 0.0 },
        time: -w.time,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(d_before: f32, d_after: f32, collided: bool) -> CarStep {
        CarStep { u: [0.5, 0.5], u_ref: [0.5, 0.5], d_before, d_after, first_reach: false, collided }
    }

    #[test]
    fn progress_is_positive_and_collision_negative() {
        let w = RewardConfig::default();
        assert!(car_reward(&w, &step(1.0, 0.99, false)).total() > 0.0, "moving toward the goal pays");
        assert!(car_reward(&w, &step(1.0, 1.01, false)).total() < 0.0, "moving away costs");
        let hit = car_reward(&w, &step(1.0, 0.99, true));
        assert!(hit.collision < 0.0 && hit.total() < 0.0, "a collision outweighs a step of progress");
        let first = car_reward(&w, &CarStep { first_reach: true, ..step(0.11, 0.09, false) });
        assert!((first.reach - 5.0).abs() < 1e-6);
    }

    #[test]
    fn deviation_from_u_ref_is_penalised_quadratically() {
        let w = RewardConfig::default();
        let s = CarStep { u: [1.5, -0.5], u_ref: [0.5, 0.5], ..step(1.0, 1.0, false) };
        let t = car_reward(&w, &s);
        assert!((t.nominal - (-0.1 * 2.0)).abs() < 1e-6);
        assert!((t.total() - (-0.2 - 0.005)).abs() < 1e-6);
    }
}
