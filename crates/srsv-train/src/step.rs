//! The optimiser step every algorithm and engine ends its update with, over parameter groups:
//! SrSv and MAT have one (the whole network, one Adam); MAPPO, rMAPPO and A2PO two (actor and
//! critic, each with its own Adam, learning rate and gradient-norm clip, as MAPPO's two
//! `clip_grad_norm_` calls and optimisers). Each engine computes a group's gradients and their
//! norm its own way (flat slices or Burn's `GradientsParams`); the rules are here once:
//!
//! ```text
//! any group's norm not finite -> the update is refused (diverged), no weight changes
//! coef = max_grad_norm / (norm + 1e-6) if norm > max_grad_norm else 1     (torch's clip_grad_norm_)
//! for each group in order: weights <- Adam_group(lr_group, coef_group * grads_group)
//! ```

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};

use crate::error::{Error, Result};

/// The clip factor of gradients of norm `norm` under `max_grad_norm` (torch's
/// `clip_grad_norm_`): `max / (norm + 1e-6)` above the bound, else 1 (a finite norm).
pub fn clip_coef(norm: f32, max_grad_norm: f32) -> f32 {
    if norm > max_grad_norm { max_grad_norm / (norm + 1e-6) } else { 1.0 }
}

/// Refuses the update when a group's gradient norm is not finite, naming each group's norm
/// (`groups`: name and norm before clipping); nothing has changed yet, so the last checkpoint
/// holds.
pub fn check_norms(groups: &[(&str, f32)]) -> Result<()> {
    if groups.iter().all(|(_, n)| n.is_finite()) {
        return Ok(());
    }
    let norms: Vec<String> = groups.iter().map(|(name, n)| format!("{name} {n}")).collect();
    Err(Error::Diverged(format!(
        "non-finite gradient norm ({}): stopping; the last checkpoint is intact",
        norms.join(", ")
    )))
}

/// One parameter group's step: its optimiser, at its learning rate, on its clipped gradients.
pub struct GroupStep<'a> {
    /// The group's optimiser (its Adam moments).
    pub optim: &'a mut ModuleOptimizer,
    /// Its learning rate.
    pub lr: f64,
    /// Its gradients, clipped ([`clip_coef`]).
    pub grads: GradientsParams,
}

/// Applies each group's step to `net`, in order.
pub fn apply<M: Module>(net: M, groups: Vec<GroupStep<'_>>) -> M {
    groups.into_iter().fold(net, |net, g| g.optim.step(g.lr, net, g.grads))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clip_is_torchs_and_a_non_finite_norm_is_a_divergence() {
        assert_eq!(clip_coef(5.0, 10.0), 1.0);
        assert_eq!(clip_coef(10.0, 10.0), 1.0);
        assert_eq!(clip_coef(20.0, 10.0), 10.0 / (20.0 + 1e-6));
        assert!(check_norms(&[("actor", 1.0), ("critic", 3.0)]).is_ok());
        let err = check_norms(&[("actor", 1.0), ("critic", f32::NAN)]).unwrap_err();
        assert!(matches!(err, Error::Diverged(_)), "{err}");
        assert!(err.to_string().contains("actor 1, critic NaN"), "{err}");
        assert!(matches!(check_norms(&[("network", f32::INFINITY)]), Err(Error::Diverged(_))));
    }
}
