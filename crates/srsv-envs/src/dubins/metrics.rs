//! Navigation metrics with the GCBF+ definitions, evaluated on every state of the episode
//! (the initial one included).

use serde::{Deserialize, Serialize};

/// Per-car flags accumulated over an episode.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct NavMetrics {
    /// Came within `reach_radius` of its goal at some step.
    pub reached: Vec<bool>,
    /// Was in collision at some step.
    pub collided: Vec<bool>,
}

impl NavMetrics {
    /// Flags for `n` cars, all false.
    pub fn new(n: usize) -> Self {
        NavMetrics { reached: vec![false; n], collided: vec![false; n] }
    }

    fn ratio(flags: impl Iterator<Item = bool>, n: usize) -> f64 {
        if n == 0 { 0.0 } else { flags.filter(|&b| b).count() as f64 / n as f64 }
    }

    /// Cars that reached their goal / cars.
    pub fn reach_ratio(&self) -> f64 {
        Self::ratio(self.reached.iter().copied(), self.reached.len())
    }

    /// Cars that never collided / cars.
    pub fn safe_ratio(&self) -> f64 {
        Self::ratio(self.collided.iter().map(|&c| !c), self.collided.len())
    }

    /// Cars that reached and never collided / cars.
    pub fn success_ratio(&self) -> f64 {
        Self::ratio(self.reached.iter().zip(&self.collided).map(|(&r, &c)| r && !c), self.reached.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ratios_follow_the_gcbf_definitions() {
        let m = NavMetrics { reached: vec![true, true, false, false], collided: vec![false, true, true, false] };
        assert_eq!(m.reach_ratio(), 0.5);
        assert_eq!(m.safe_ratio(), 0.5);
        assert_eq!(m.success_ratio(), 0.25);
    }
}
