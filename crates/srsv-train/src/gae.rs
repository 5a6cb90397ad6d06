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

/// Agent `i`'s TD error at step `t` and whether its episode goes on after `t` (`1 - done_t`).
fn td_error(input: &GaeInput<'_>, gamma: f32, t: usize, i: usize) -> (f32, f32) {
    let (t_len, n) = (input.steps, input.n);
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
    (input.rewards[t] + gamma * next_v * not_term - input.values[k], not_done)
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
            let (delta, not_done) = td_error(input, gamma, t, i);
            let a = delta + gamma * lambda * not_done * next_adv;
            adv[k] = a;
            ret[k] = a + input.values[k];
            next_adv = a;
        }
    }
    (adv, ret)
}

/// A2PO's off-policy trace advantage of agent `i` (`../shared/research/a2po.md` §5), the O(T)
/// backward form of
///
/// ```text
/// A_t = sum_{l >= t} (gamma lambda)^{l-t} prod_{q=t+1..l} (c_q m_q) delta_l
///     = delta_t + gamma lambda c_{t+1} m_{t+1} A_{t+1}
/// ```
///
/// with `delta_t` as in [`gae`] and `m_{t+1} = 1 - done_t`; `coef` `[T * n]` holds `c_t` per step
/// and agent (A2PO: `lambda min(1, rho_t)` or `min(1, rho_t)`, `rho_t` the product of the
/// preceding agents' ratios). With `c = 1` this is [`gae`]'s advantage. Returns the
/// advantages of `agents` `[T * n]` (other agents' entries 0).
pub fn trace_advantages(input: &GaeInput<'_>, coef: &[f32], agents: &[usize], gamma: f32, lambda: f32) -> Vec<f32> {
    let (t_len, n) = (input.steps, input.n);
    let mut adv = vec![0.0f32; t_len * n];
    for &i in agents {
        let mut next = 0.0f32;
        for t in (0..t_len).rev() {
            let k = t * n + i;
            let (delta, not_done) = td_error(input, gamma, t, i);
            let c_next = if t + 1 < t_len { coef[k + n] } else { 0.0 };
            let a = delta + gamma * lambda * c_next * not_done * next;
            adv[k] = a;
            next = a;
        }
    }
    adv
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The O(T) recursion equals the note's O(T^2) sum, with episode ends, for both of A2PO's
    /// lambda choices; with every `c = 1` and a single lambda it is GAE.
    #[test]
    fn the_trace_recursion_equals_the_direct_sum() {
        let (t_len, n) = (9, 2);
        let v: Vec<f32> = (0..t_len * n).map(|k| ((k as f32) * 0.7).sin() * 3.0).collect();
        let rewards: Vec<f32> = (0..t_len).map(|t| ((t as f32) * 1.3).cos()).collect();
        let terminated: Vec<bool> = (0..t_len).map(|t| t == 3).collect();
        let truncated: Vec<bool> = (0..t_len).map(|t| t == 6).collect();
        let finals: Vec<f32> = (0..t_len * n).map(|k| k as f32 * 0.1).collect();
        let input = GaeInput {
            steps: t_len,
            n,
            rewards: &rewards,
            terminated: &terminated,
            truncated: &truncated,
            values: &v,
            final_values: &finals,
            last_values: &[0.5, -0.5],
        };
        let (gamma, lambda) = (0.97f32, 0.9f32);
        let rho: Vec<f32> = (0..t_len * n).map(|k| 0.6 + 0.15 * (k % 6) as f32).collect();
        for double in [true, false] {
            let coef: Vec<f32> = rho.iter().map(|r| if double { lambda } else { 1.0 } * r.min(1.0)).collect();
            let fast = trace_advantages(&input, &coef, &[0, 1], gamma, lambda);
            // delta_l from the GAE with lambda = 0 (A = delta).
            let (delta, _) = gae(&input, gamma, 0.0);
            for i in 0..n {
                for t in 0..t_len {
                    let mut sum = 0.0f64;
                    for l in t..t_len {
                        let mut w = f64::from(gamma * lambda).powi((l - t) as i32);
                        for q in t + 1..=l {
                            let m = if terminated[q - 1] || truncated[q - 1] { 0.0 } else { 1.0 };
                            w *= f64::from(coef[q * n + i]) * m;
                        }
                        sum += w * f64::from(delta[l * n + i]);
                    }
                    let got = f64::from(fast[t * n + i]);
                    assert!((got - sum).abs() < 1e-4, "double {double}, agent {i}, t {t}: {got} vs {sum}");
                }
            }
        }
        let ones = vec![1.0f32; t_len * n];
        let (g, _) = gae(&input, gamma, lambda);
        let tr = trace_advantages(&input, &ones, &[0, 1], gamma, lambda);
        assert!(g.iter().zip(&tr).all(|(a, b)| (a - b).abs() < 1e-5));
    }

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
