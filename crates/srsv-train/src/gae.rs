//! Per-agent generalised advantage estimation with the team reward.
//!
//! For agent i with its own value V^i: `delta_t = r_t + gamma * V^i_next * (1 - terminated_t) - V^i_t`,
//! `A_t = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}`, `R_t = A_t + V^i_t`, where
//! `done_t` ends the episode either way and `V^i_next` is the value of the next observation of
//! the same episode: after a time-limit truncation that is the episode's final observation
//! (bootstrapped; MAT treats truncation as terminal, we keep the distinction), at the end of
//! the rollout a fresh decode of the last observation.

/// One env copy's rollout, time-major, all slices with `steps` rows.
pub struct GaeInput<'a> {
    /// Steps T.
    pub steps: usize,
    /// Agents n.
    pub n: usize,
    /// Team rewards `[T]`.
    pub rewards: &'a [f32],
    /// Terminal flags `[T]`.
    pub terminated: &'a [bool],
    /// Truncation flags `[T]`.
    pub truncated: &'a [bool],
    /// Values (real scale) `[T * n]`.
    pub values: &'a [f32],
    /// Values of the final observation of episodes truncated at step t `[T * n]` (read only
    /// where `truncated`).
    pub final_values: &'a [f32],
    /// Values of the observation after the last step `[n]`.
    pub last_values: &'a [f32],
}

/// Advantages and returns `[T * n]`.
pub fn gae(input: &GaeInput<'_>, gamma: f32, lambda: f32) -> (Vec<f32>, Vec<f32>) {
    let (t_len, n) = (input.steps, input.n);
    let mut adv = vec![0.0f32; t_len * n];
    let mut ret = vec![0.0f32; t_len * n];
    for i in 0..n {
        let mut next_adv = 0.0f32;
        for t in (0..t_len).rev() {
            let k = t * n + i;
            let next_v = if input.truncated[t] {
                input.final_values[k]
            } else if t + 1 == t_len {
                input.last_values[i]
            } else {
                input.values[k + n]
            };
            let not_term = if input.terminated[t] { 0.0 } else { 1.0 };
            let not_done = if input.terminated[t] || input.truncated[t] { 0.0 } else { 1.0 };
            let delta = input.rewards[t] + gamma * next_v * not_term - input.values[k];
            let a = delta + gamma * lambda * not_done * next_adv;
            adv[k] = a;
            ret[k] = a + input.values[k];
            next_adv = a;
        }
    }
    (adv, ret)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_a_hand_computed_rollout() {
        // One agent, 3 steps: episode ends terminal at t=1, then one step of a new episode.
        let (g, l) = (0.9f32, 0.5f32);
        let v = [1.0, 2.0, 3.0];
        let input = GaeInput {
            steps: 3,
            n: 1,
            rewards: &[1.0, 2.0, 0.5],
            terminated: &[false, true, false],
            truncated: &[false, false, false],
            values: &v,
            final_values: &[0.0; 3],
            last_values: &[4.0],
        };
        let (a, r) = gae(&input, g, l);
        let d2 = 0.5 + g * 4.0 - 3.0;
        let d1 = 2.0 - 2.0; // terminal: no bootstrap
        let d0 = 1.0 + g * 2.0 - 1.0;
        let want = [d0 + g * l * d1, d1, d2];
        for k in 0..3 {
            assert!((a[k] - want[k]).abs() < 1e-6, "t={k}: {} vs {}", a[k], want[k]);
            assert!((r[k] - (want[k] + v[k])).abs() < 1e-6);
        }
    }

    #[test]
    fn truncation_bootstraps_from_the_final_observation_and_cuts_the_trace() {
        let v = [1.0, 2.0, 1.0, 2.0];
        let input = GaeInput {
            steps: 2,
            n: 2,
            rewards: &[0.0, 1.0],
            terminated: &[false, false],
            truncated: &[true, false],
            values: &v,
            final_values: &[10.0, 20.0, 0.0, 0.0],
            last_values: &[5.0, 6.0],
        };
        let (a, _) = gae(&input, 1.0, 1.0);
        // t=0 truncated: delta = 0 + V_final - V, and no trace from t=1 (a new episode).
        assert!((a[0] - 9.0).abs() < 1e-6 && (a[1] - 18.0).abs() < 1e-6);
        assert!((a[2] - (1.0 + 5.0 - 1.0)).abs() < 1e-6 && (a[3] - (1.0 + 6.0 - 2.0)).abs() < 1e-6);
    }
}
