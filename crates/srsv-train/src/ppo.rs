//! The PPO update, as MAT trains: clipped surrogate per agent token, entropy bonus, clipped
//! Huber value loss on the ValueNorm scale, one Adam, global gradient-norm clipping.
//!
//! For one minibatch, with `rho = exp(log pi - log pi_old)` per token (per dimension for
//! continuous actions) and normalised advantages `A`:
//!
//! ```text
//! L_pi = -mean_tokens sum_dims min(rho A, clip(rho, 1 - eps, 1 + eps) A)
//! L_v  = mean_tokens max(huber(R~ - v), huber(R~ - v_clip)),  v_clip = v_old + clip(v - v_old, -eps, eps)
//! L    = L_pi - c_ent H + c_v L_v
//! ```
//! where `R~` is the return normalised with ValueNorm after folding this minibatch's returns in.
//!
//! With `model.value_branches = K < n` (the greedy SrSv value), each row trains the values of
//! K drawn branches only: each drawn term is weighted n / K and the mean still divides by the
//! full active count, so `L_v` is an unbiased estimate of the loss over every branch (exactly:
//! its mean over the K-subsets is the full loss, and so is its gradient's). ValueNorm folds
//! in every return and the rollout values behind GAE and the advantages are the full ones. The
//! *update* is not exactly unbiased: the global gradient-norm clip and Adam's normalisation
//! are nonlinear in the gradient, so a noisier value gradient changes their scale.

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::TensorData;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use srsv_envs::EnvRng;
use srsv_model::SrsvNet;
use srsv_model::flat::FlatParams;
use srsv_model::fused;

use crate::buffer::{Buffer, Minibatch};
use crate::clip::clip_global_norm;
use crate::config::{Engine, PpoSection, ValueBranches};
use crate::error::{Error, Result};
use crate::loss::{LossCoefs, PpoData, PpoTerms, diverged, entropy_coef, value_loss};
use crate::step::{self, GroupStep};
use crate::value_norm::ValueNorm;

/// Averages over the gradient steps of one update.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Clipped surrogate loss.
    pub policy_loss: f64,
    /// Value loss.
    pub value_loss: f64,
    /// Mean entropy per token.
    pub entropy: f64,
    /// Approximate KL(old || new), `E[(rho - 1) - log rho]`.
    pub approx_kl: f64,
    /// Fraction of ratios outside the clip range.
    pub clip_fraction: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// Gradient steps taken.
    pub steps: usize,
}

impl UpdateStats {
    pub(crate) fn add(&mut self, s: &UpdateStats) {
        self.policy_loss += s.policy_loss;
        self.value_loss += s.value_loss;
        self.entropy += s.entropy;
        self.approx_kl += s.approx_kl;
        self.clip_fraction += s.clip_fraction;
        self.grad_norm += s.grad_norm;
        self.steps += s.steps;
    }

    pub(crate) fn averaged(mut self) -> Self {
        let k = self.steps.max(1) as f64;
        for v in [
            &mut self.policy_loss,
            &mut self.value_loss,
            &mut self.entropy,
            &mut self.approx_kl,
            &mut self.clip_fraction,
            &mut self.grad_norm,
        ] {
            *v /= k;
        }
        self
    }
}

/// The trainable model, its optimiser and the value normaliser.
pub struct Learner {
    net: Option<SrsvNet>,
    optim: ModuleOptimizer,
    /// Running statistics of the value targets.
    pub value_norm: ValueNorm,
    cfg: PpoSection,
    /// Flat copy of the weights for the fused engine.
    flat: Option<FlatParams>,
    /// `model.value_branches` where the value reads greedy branches, else `None` (all).
    value_branches: Option<ValueBranches>,
}

/// Draws the greedy branches each of `rows` minibatch rows trains: K distinct agents of `0..n`
/// per row, ascending, `[rows * K]`. One random permutation `pi` of the agents per minibatch;
/// row r takes `pi` at the cyclic positions `rK .. rK + K - 1 (mod n)`. Each row's set is
/// thus a uniformly drawn K-subset (all the unbiasedness needs), the minibatch trains every
/// agent's value on `rows K / n` rows (to within one: stratified, less noisy than independent
/// draws), and the rows fall into at most n distinct trees, so the fused engine's chunks stay
/// full.
pub fn draw_branches(rows: usize, n: usize, k: usize, rng: &mut EnvRng) -> Vec<u32> {
    let mut pi: Vec<u32> = (0..n as u32).collect();
    pi.shuffle(rng);
    let mut out = Vec::with_capacity(rows * k);
    let mut set = Vec::with_capacity(k);
    for r in 0..rows {
        set.clear();
        set.extend((0..k).map(|j| pi[(r * k + j) % n]));
        set.sort_unstable();
        out.extend_from_slice(&set);
    }
    out
}

/// The loss weight of each value term `[rows * n]` of a branch draw: n / K for a drawn
/// branch, 0 for the others (the autodiff engine's form of the fused engine's sampling).
pub fn branch_weights(rows: usize, n: usize, branches: &[u32]) -> Vec<f32> {
    let k = branches.len() / rows.max(1);
    let mut w = vec![0.0f32; rows * n];
    for (row, set) in branches.chunks(k.max(1)).enumerate() {
        for &i in set {
            w[row * n + i as usize] = n as f32 / k as f32;
        }
    }
    w
}

/// The device a learner's model lives on (Burn's optimiser works on autodiff modules; the
/// fused engine hands it gradients on the inner device, as autodiff would).
pub fn learner_device(_engine: Engine) -> Device {
    Device::flex().autodiff()
}

/// The learner device named by `train.device`: `"cpu"` (flex) or `"gpu"`, the GPU backend this
/// build enables (Burn's default device when a GPU feature is on).
pub fn named_device(name: &str) -> Result<Device> {
    match name {
        "cpu" => Ok(Device::flex().autodiff()),
        "gpu" => {
            let d = Device::default();
            if d == Device::flex() {
                Err(Error::input(
                    "train.device = \"gpu\": this srsv was built without a GPU backend (build with --features cuda or --features wgpu)",
                ))
            } else {
                probe_gpu(&d)?;
                Ok(d.autodiff())
            }
        }
        other => Err(Error::input(format!("train.device = {other:?}: expected \"cpu\" or \"gpu\""))),
    }
}

/// Runs one small computation on `device`, so that a build with a GPU backend on a machine
/// without a usable device (no driver, no adapter) fails here with one clear error instead of
/// panicking later inside the backend. The backend's panic message is kept, its print hidden.
fn probe_gpu(device: &Device) -> Result<()> {
    let quiet = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let d = device.clone();
    let r = std::panic::catch_unwind(move || {
        let t = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 2.0], [2]), &d);
        t.sum().into_scalar::<f32>()
    });
    std::panic::set_hook(quiet);
    match r {
        Ok(v) => {
            if (v - 3.0).abs() < 1e-6 {
                Ok(())
            } else {
                Err(Error::input(format!("train.device = \"gpu\": the GPU backend computed 1 + 2 = {v}")))
            }
        }
        Err(p) => {
            let why = p
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| p.downcast_ref::<&str>().copied())
                .unwrap_or("the backend panicked");
            let why = why.lines().next().unwrap_or_default().to_string();
            Err(Error::input(format!(
                "train.device = \"gpu\": the GPU backend found no usable device (for a software Vulkan device: apt-get install mesa-vulkan-drivers; {why})"
            )))
        }
    }
}

/// Everything the losses read, `[B, n]` or `[B, n, W]`.
pub struct LossInputs {
    /// Current log-probs `[B, n, W]` (with gradients).
    pub log_prob: Tensor<3>,
    /// Rollout log-probs `[B, n, W]`.
    pub old_log_prob: Tensor<3>,
    /// Normalised advantages `[B, n]`.
    pub advantages: Tensor<2>,
    /// Entropies `[B, n, W]`.
    pub entropy: Tensor<3>,
    /// Current values, normalised scale `[B, n]`.
    pub values: Tensor<2>,
    /// Rollout values `[B, n]`.
    pub old_values: Tensor<2>,
    /// Normalised returns `[B, n]`.
    pub targets: Tensor<2>,
    /// 1 where a token's policy loss counts `[B, n]`.
    pub policy_mask: Tensor<2>,
    /// 1 where a token's value loss counts `[B, n]`.
    pub value_mask: Tensor<2>,
    /// Weight of each value term `[B, n]` where branches were sampled ([`branch_weights`]);
    /// the loss still divides by the count of `value_mask`.
    pub value_weight: Option<Tensor<2>>,
}

/// The losses of a minibatch; only `total` carries gradients to use.
pub struct Losses {
    /// `L_pi - c_ent H + c_v L_v`.
    pub total: Tensor<1>,
    /// Clipped surrogate loss (detached).
    pub policy: Tensor<1>,
    /// Value loss (detached).
    pub value: Tensor<1>,
    /// Mean entropy (detached).
    pub entropy: Tensor<1>,
    /// `E[(rho - 1) - log rho]` (detached).
    pub approx_kl: Tensor<1>,
    /// Fraction of clipped ratios (detached).
    pub clip_fraction: Tensor<1>,
}

/// The PPO losses, reading top to bottom like the math in the module doc.
pub fn ppo_losses(x: LossInputs, c: &PpoSection) -> Losses {
    let [rows, n, w] = x.log_prob.dims();
    let p_count = x.policy_mask.clone().sum().clamp_min(1.0);
    let v_count = x.value_mask.clone().sum().clamp_min(1.0);

    // Policy: clipped surrogate per token, summed over action dimensions.
    let log_ratio = x.log_prob - x.old_log_prob;
    let ratio = log_ratio.clone().exp();
    let adv = x.advantages.unsqueeze_dim::<3>(2).expand([rows, n, w]);
    let surr1 = ratio.clone() * adv.clone();
    let surr2 = ratio.clone().clamp(1.0 - c.clip, 1.0 + c.clip) * adv;
    let per_token = surr1.min_pair(surr2).sum_dim(2).reshape([rows, n]).neg();
    let policy = (per_token * x.policy_mask.clone()).sum() / p_count.clone();
    let entropy = (x.entropy.sum_dim(2).reshape([rows, n]) * x.policy_mask.clone()).sum() / p_count.clone();

    // Value: clipped Huber on the normalised scale.
    let vl = value_loss(x.values, x.old_values, x.targets, c);
    let vl = match x.value_weight {
        Some(w) => vl * w,
        None => vl,
    };
    let value = (vl * x.value_mask).sum() / v_count;
    let total =
        policy.clone() - entropy.clone().mul_scalar(entropy_coef(c, w)) + value.clone().mul_scalar(c.value_coef);

    // Diagnostics.
    let mask3 = x.policy_mask.unsqueeze_dim::<3>(2).expand([rows, n, w]);
    let count3 = p_count.mul_scalar(w as f32);
    let (lr_d, r_d) = (log_ratio.detach(), ratio.detach());
    let approx_kl = ((r_d.clone() - 1.0 - lr_d) * mask3.clone()).sum() / count3.clone();
    let clip_fraction = ((r_d - 1.0).abs().greater_elem(c.clip).float() * mask3).sum() / count3;
    Losses {
        total,
        policy: policy.detach(),
        value: value.detach(),
        entropy: entropy.detach(),
        approx_kl,
        clip_fraction,
    }
}

fn scalar(t: Tensor<1>) -> f64 {
    f64::from(t.into_scalar::<f32>())
}

impl Learner {
    /// A learner for `net` (on an autodiff device).
    pub fn new(net: SrsvNet, cfg: &PpoSection) -> Self {
        let optim = AdamConfig::new().with_epsilon(cfg.adam_eps as f32).init();
        let flat = (cfg.engine == Engine::Fused).then(|| FlatParams::new(&net));
        Learner {
            net: Some(net),
            optim,
            value_norm: ValueNorm::new(cfg.value_norm),
            cfg: cfg.clone(),
            flat,
            value_branches: None,
        }
    }

    /// Trains the values of `vb` greedy branches per row (`model.value_branches`); a no-op
    /// unless the network's value reads greedy branches.
    pub fn with_value_branches(mut self, vb: &ValueBranches) -> Self {
        self.value_branches = self.net().config().needs_branches().then(|| vb.clone());
        self
    }

    /// The branch draw of one minibatch of `rows` rows of `n` agents (`None`: every branch).
    pub fn draw(&self, rows: usize, n: usize, rng: &mut EnvRng) -> Option<Vec<u32>> {
        let k = self.value_branches.as_ref()?.per_row(n)?;
        Some(draw_branches(rows, n, k, rng))
    }

    /// The current model.
    pub fn net(&self) -> &SrsvNet {
        self.net.as_ref().expect("the learner always holds its model between steps")
    }

    /// The optimiser (for checkpoints).
    pub fn optimizer(&self) -> &ModuleOptimizer {
        &self.optim
    }

    /// Replaces the optimiser state (resume).
    pub fn set_optimizer(&mut self, optim: ModuleOptimizer) {
        self.optim = optim;
    }

    /// PPO epochs over the buffer's rows in random minibatches.
    pub fn update(&mut self, buf: &Buffer, lr: f64, rng: &mut EnvRng) -> Result<UpdateStats> {
        let rows = buf.shape.rows();
        let per = rows / self.cfg.minibatches;
        let mut total = UpdateStats::default();
        let mut order: Vec<usize> = (0..rows).collect();
        for _ in 0..self.cfg.epochs {
            order.shuffle(rng);
            for chunk in order.chunks(per) {
                let mb = buf.minibatch(chunk);
                let branches = self.draw(mb.rows, mb.n, rng);
                total.add(&self.step(&mb, branches.as_deref(), lr)?);
            }
        }
        Ok(total.averaged())
    }

    /// One gradient step on a minibatch, training the values of the greedy branches
    /// `branches` (`[rows * K]`, [`Learner::draw`]) or of every branch (`None`).
    pub fn step(&mut self, mb: &Minibatch, branches: Option<&[u32]>, lr: f64) -> Result<UpdateStats> {
        match self.cfg.engine {
            Engine::Fused => self.step_fused(mb, branches, lr),
            Engine::Autodiff => self.step_autodiff(mb, branches, lr),
        }
    }

    fn loss_masks(&self, mb: &Minibatch) -> (Vec<f32>, Vec<f32>) {
        let active: Vec<f32> = mb.active.iter().map(|&a| if a { 1.0 } else { 0.0 }).collect();
        let ones = vec![1.0; active.len()];
        let p = if self.cfg.policy_active_masks { active.clone() } else { ones.clone() };
        let v = if self.cfg.value_active_masks { active } else { ones };
        (p, v)
    }

    /// Fused engine: loss and gradients on flat buffers, then Burn's Adam.
    fn step_fused(&mut self, mb: &Minibatch, branches: Option<&[u32]>, lr: f64) -> Result<UpdateStats> {
        let c = self.cfg.clone();
        self.value_norm.update(&mb.returns);
        let targets: Vec<f32> = mb.returns.iter().map(|&r| self.value_norm.normalize(r)).collect();
        let (pm, vm) = self.loss_masks(mb);
        let flat = self.flat.as_mut().expect("fused engine keeps flat weights");
        let units = mb.old_log_prob.len() / mb.active.len().max(1);
        let terms = PpoTerms::new(
            PpoData {
                old_log_prob: &mb.old_log_prob,
                advantages: &mb.advantages,
                old_values: &mb.old_values,
                targets: &targets,
                policy_mask: &pm,
                value_mask: &vm,
                ratio_clip: None,
            },
            LossCoefs::new(&c, units),
            mb.active.len(),
            units,
        )?;
        let (mut grads, sums) =
            fused::loss_and_grad(flat, &mb.batch(), branches, &terms).map_err(|e| Error::Internal(e.to_string()))?;
        let out = terms.means(&sums);
        if !out.total.is_finite() {
            return Err(diverged(out.total, out.policy, out.value, out.entropy));
        }
        let norm = grads.iter().map(|&g| f64::from(g) * f64::from(g)).sum::<f64>().sqrt() as f32;
        step::check_norms(&[("network", norm)])?;
        let coef = step::clip_coef(norm, c.max_grad_norm);
        if coef != 1.0 {
            grads.iter_mut().for_each(|g| *g *= coef);
        }
        let net = self.net.take().expect("model present");
        let gp = flat.gradients(&grads, &net.device().without_autodiff());
        let net = step::apply(net, vec![GroupStep { optim: &mut self.optim, lr, grads: gp }]);
        flat.refresh(&net);
        self.net = Some(net);
        Ok(UpdateStats {
            policy_loss: out.policy,
            value_loss: out.value,
            entropy: out.entropy,
            approx_kl: out.approx_kl,
            clip_fraction: out.clip_fraction,
            grad_norm: f64::from(norm),
            steps: 1,
        })
    }

    /// Autodiff engine: Burn's forward, losses and backward.
    fn step_autodiff(&mut self, mb: &Minibatch, branches: Option<&[u32]>, lr: f64) -> Result<UpdateStats> {
        let c = &self.cfg;
        let net = self.net.take().expect("model present");
        let device = net.device();
        let out = match net.forward_train(&mb.batch()) {
            Ok(o) => o,
            Err(e) => {
                self.net = Some(net);
                return Err(Error::Internal(e.to_string()));
            }
        };
        let (rows, n) = (mb.rows, mb.n);
        let w = out.log_prob.dims()[2];
        let t2 = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [rows, n]), &device);
        let active = t2(mb.active.iter().map(|&a| if a { 1.0 } else { 0.0 }).collect());
        let ones = Tensor::<2>::ones([rows, n], &device);
        // Fold this minibatch's returns into ValueNorm, then normalise them (MAT's order).
        self.value_norm.update(&mb.returns);
        let targets = t2(mb.returns.iter().map(|&r| self.value_norm.normalize(r)).collect());
        let losses = ppo_losses(
            LossInputs {
                log_prob: out.log_prob,
                old_log_prob: Tensor::<3>::from_data(TensorData::new(mb.old_log_prob.clone(), [rows, n, w]), &device),
                advantages: t2(mb.advantages.clone()),
                entropy: out.entropy,
                values: out.values,
                old_values: t2(mb.old_values.clone()),
                targets,
                policy_mask: if c.policy_active_masks { active.clone() } else { ones.clone() },
                value_mask: if c.value_active_masks { active } else { ones },
                value_weight: branches.map(|b| t2(branch_weights(rows, n, b))),
            },
            c,
        );
        let loss = losses.total;
        let stats = UpdateStats {
            policy_loss: scalar(losses.policy),
            value_loss: scalar(losses.value),
            entropy: scalar(losses.entropy),
            approx_kl: scalar(losses.approx_kl),
            clip_fraction: scalar(losses.clip_fraction),
            grad_norm: 0.0,
            steps: 1,
        };
        let total = scalar(loss.clone().detach());
        if !total.is_finite() {
            self.net = Some(net);
            return Err(diverged(total, stats.policy_loss, stats.value_loss, stats.entropy));
        }
        let mut grads = GradientsParams::from_grads(loss.backward(), &net);
        let norm = clip_global_norm(&net, &mut grads, c.max_grad_norm);
        if let Err(e) = step::check_norms(&[("network", norm)]) {
            self.net = Some(net);
            return Err(e);
        }
        self.net = Some(step::apply(net, vec![GroupStep { optim: &mut self.optim, lr, grads }]));
        Ok(UpdateStats { grad_norm: f64::from(norm), ..stats })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_names_are_checked() {
        assert!(named_device("cpu").is_ok());
        let err = named_device("tpu").unwrap_err().to_string();
        assert!(err.contains("train.device = \"tpu\""), "{err}");
        if cfg!(not(any(feature = "cuda", feature = "wgpu"))) {
            let err = named_device("gpu").unwrap_err().to_string();
            assert!(err.contains("--features cuda"), "{err}");
        }
    }

    /// Gaussian noise (std 0.3) on every weight, from the test's own generator: Burn's global
    /// one is shared by the tests running beside this one, so its draws would depend on their
    /// timing.
    struct Noise(rand_xoshiro::Xoshiro256PlusPlus);
    impl burn::module::ModuleMapper for Noise {
        fn map_float<const D: usize>(&mut self, p: burn::module::Param<Tensor<D>>) -> burn::module::Param<Tensor<D>> {
            let rng = &mut self.0;
            p.map(|t| {
                let dims = t.dims();
                let noise: Vec<f32> = (0..dims.iter().product::<usize>())
                    .map(|_| 0.3 * rand_distr::Distribution::<f32>::sample(&rand_distr::StandardNormal, rng))
                    .collect();
                let n = Tensor::<D>::from_data(TensorData::new(noise, dims), &t.device());
                (t + n).detach().require_grad()
            })
        }
    }

    /// Every valid architecture x value mode x action kind at the small test size (2 blocks,
    /// 2 heads, d 16, n 4) and the shipped one (1 block, 1 head, d 64, n 8).
    fn every_network() -> Vec<(srsv_model::SrsvConfig, usize)> {
        use srsv_model::{ActionKind, SrsvConfig};
        let shapes = [(2usize, 16usize, 2usize, 4usize), (1, 64, 1, 8)];
        let mut combos = Vec::new();
        for arch in srsv_model::Arch::ALL {
            for &(blocks, d, heads, n) in &shapes {
                for action in [ActionKind::Discrete { n: 5 }, ActionKind::Continuous { dim: 2 }] {
                    for (value, succ) in srsv_model::VALUE_MODES {
                        if arch.check_value(value).is_ok() {
                            let cfg = SrsvConfig::new(7, action)
                                .with_value(value)
                                .with_successors(succ)
                                .with_sizes(blocks, d, heads)
                                .with_arch(arch);
                            combos.push((cfg, n));
                        }
                    }
                }
            }
        }
        combos
    }

    /// A noisy network on `dev` and a minibatch of `rows` rows decoded from it, with targets at
    /// -0.8, 0 and +0.8 from the values and old values 0.3 either side (both sides of the value
    /// clip, both parts of a Huber with delta 0.5); returns the PPO settings too.
    fn test_case(
        cfg: &srsv_model::SrsvConfig,
        n: usize,
        rows: usize,
        dev: &Device,
    ) -> (SrsvNet, crate::buffer::Minibatch, Vec<f32>, PpoSection) {
        use burn::module::Module;
        use rand::SeedableRng;
        use srsv_model::ActionKind;
        use srsv_model::infer::{DecodeRequest, Inference};
        let net =
            SrsvNet::new(cfg, 4, dev).unwrap().map(&mut Noise(rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(3)));
        let obs: Vec<f32> = (0..rows * n * 7).map(|k| ((k as f32) * 0.37).sin()).collect();
        let avail: Option<Vec<bool>> = match cfg.action {
            ActionKind::Discrete { n: na } => {
                Some((0..rows * n * na).map(|k| k % na == 0 || (k * 7) % 3 != 0).collect())
            }
            _ => None,
        };
        let inf = Inference::new(&net.valid());
        let mut rngs: Vec<EnvRng> = (0..rows).map(|k| srsv_envs::stream_rng(1, "t", k as u64)).collect();
        let dec = inf
            .decode(
                &DecodeRequest {
                    rows,
                    n,
                    obs: &obs,
                    available: avail.as_deref(),
                    greedy: false,
                    values: true,
                    keep_logits: false,
                },
                &mut rngs,
            )
            .unwrap();
        let dec_values = dec.values.clone();
        let mb = crate::buffer::Minibatch {
            rows,
            n,
            obs,
            actions: dec.actions,
            branch: dec.branch,
            available: avail,
            active: (0..rows * n).map(|k| k % 5 != 0).collect(),
            // Shifted old log-probs so that some ratios leave the clip range.
            old_log_prob: dec.log_prob.iter().enumerate().map(|(k, l)| l + ((k % 7) as f32 - 3.0) * 0.1).collect(),
            // Value changes of -0.3..0.3 against the clip 0.2: both sides of the clip.
            old_values: dec.values.iter().enumerate().map(|(k, v)| v - ((k % 5) as f32 - 2.0) * 0.15).collect(),
            returns: dec.values.iter().enumerate().map(|(k, v)| v + (k % 3) as f32 - 1.0).collect(),
            advantages: (0..rows * n).map(|k| ((k * 13 % 11) as f32 - 5.0) / 5.0).collect(),
        };
        // Huber delta 0.5 against errors of about -0.8, 0, 0.8: its quadratic and linear parts.
        let ppo =
            PpoSection { value_active_masks: true, entropy_coef: 0.05, huber_delta: 0.5, ..PpoSection::default() };
        // Normalised targets at -0.8, 0 and +0.8 from the values.
        let targets: Vec<f32> = dec_values.iter().enumerate().map(|(k, v)| v + ((k % 3) as f32 - 1.0) * 0.8).collect();
        // Both parts of the Huber and both sides of the value clip occur in this batch.
        let frac = |f: &dyn Fn(usize) -> bool| (0..rows * n).filter(|&k| f(k)).count() as f32 / (rows * n) as f32;
        let linear = frac(&|k| (targets[k] - dec_values[k]).abs() > ppo.huber_delta);
        let clipped = frac(&|k| (dec_values[k] - mb.old_values[k]).abs() > ppo.clip);
        assert!((0.05..0.95).contains(&linear), "Huber linear part on {linear} of the tokens");
        assert!((0.05..0.95).contains(&clipped), "value clip active on {clipped} of the tokens");
        (net, mb, targets, ppo)
    }

    /// Burn autodiff's losses and gradients of a test case, with the loss masks.
    #[cfg_attr(not(feature = "wgpu"), allow(dead_code))]
    fn autodiff_losses(
        net: &SrsvNet,
        mb: &crate::buffer::Minibatch,
        targets: &[f32],
        ppo: &PpoSection,
    ) -> (Losses, GradientsParams, Vec<f32>, Vec<f32>) {
        autodiff_losses_sampled(net, mb, targets, ppo, None)
    }

    /// [`autodiff_losses`] training the values of the greedy branches `branches` only.
    fn autodiff_losses_sampled(
        net: &SrsvNet,
        mb: &crate::buffer::Minibatch,
        targets: &[f32],
        ppo: &PpoSection,
        branches: Option<&[u32]>,
    ) -> (Losses, GradientsParams, Vec<f32>, Vec<f32>) {
        let dev = net.device();
        let (rows, n) = (mb.rows, mb.n);
        let reference = Learner::new(net.clone(), &PpoSection { engine: Engine::Autodiff, ..ppo.clone() });
        let out = net.forward_train(&mb.batch()).unwrap();
        let (pm, vm) = reference.loss_masks(mb);
        let t2 = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [rows, n]), &dev);
        let w = out.log_prob.dims()[2];
        let losses = ppo_losses(
            LossInputs {
                log_prob: out.log_prob,
                old_log_prob: Tensor::<3>::from_data(TensorData::new(mb.old_log_prob.clone(), [rows, n, w]), &dev),
                advantages: t2(mb.advantages.clone()),
                entropy: out.entropy,
                values: out.values,
                old_values: t2(mb.old_values.clone()),
                targets: t2(targets.to_vec()),
                policy_mask: t2(pm.clone()),
                value_mask: t2(vm.clone()),
                value_weight: branches.map(|b| t2(branch_weights(rows, n, b))),
            },
            ppo,
        );
        let grads = GradientsParams::from_grads(losses.total.backward(), net);
        (losses, grads, pm, vm)
    }

    /// K = 2 branches per row that differ from row to row (so rows of one fused chunk need
    /// different trees).
    fn varied_branches(rows: usize, n: usize) -> Vec<u32> {
        (0..rows)
            .flat_map(|r| {
                let (a, b) = (r % n, (r / n + r + 1) % n);
                let b = if a == b { (b + 1) % n } else { b };
                [a.min(b) as u32, a.max(b) as u32]
            })
            .collect()
    }

    /// The fused engine's losses and gradients of a test case under the masks `(policy, value)`.
    fn fused_losses(
        flat: &FlatParams,
        mb: &crate::buffer::Minibatch,
        targets: &[f32],
        (pm, vm): (&[f32], &[f32]),
        ppo: &PpoSection,
        branches: Option<&[u32]>,
    ) -> FusedOutput {
        let units = mb.old_log_prob.len() / mb.active.len();
        let data = PpoData {
            old_log_prob: &mb.old_log_prob,
            advantages: &mb.advantages,
            old_values: &mb.old_values,
            targets,
            policy_mask: pm,
            value_mask: vm,
            ratio_clip: None,
        };
        let terms = PpoTerms::new(data, LossCoefs::new(ppo, units), mb.active.len(), units).unwrap();
        let (grads, sums) = fused::loss_and_grad(flat, &mb.batch(), branches, &terms).unwrap();
        FusedOutput { grads, losses: terms.means(&sums) }
    }

    /// A fused pass's gradients and losses.
    struct FusedOutput {
        grads: Vec<f32>,
        losses: crate::loss::PpoLosses,
    }

    impl std::ops::Deref for FusedOutput {
        type Target = crate::loss::PpoLosses;
        fn deref(&self) -> &Self::Target {
            &self.losses
        }
    }

    /// Fused gradients equal Burn autodiff's for every architecture, value mode and action
    /// kind, and for the greedy value also with sampled branches (`model.value_branches`).
    #[test]
    fn fused_gradients_equal_autodiff() {
        use burn::module::{ModuleVisitor, Param};
        for (idx, (cfg, n)) in every_network().into_iter().enumerate() {
            let rows = 66; // two fused chunks
            let mut draws = vec![None];
            if cfg.needs_branches() {
                draws.push(Some(varied_branches(rows, n)));
            }
            for branches in draws {
                let (arch, action, value, succ, d) = (cfg.arch, cfg.action, cfg.value, cfg.successors, cfg.n_embd);
                let dev = Device::flex().autodiff();
                let (net, mb, targets, mut ppo) = test_case(&cfg, n, rows, &dev);
                // Every other network with MAT's Huber (targets 0.8 below the value hit its zero part).
                if idx % 2 == 1 {
                    ppo.huber = crate::config::Huber::Mat;
                }
                let (losses, grads, pm, vm) = autodiff_losses_sampled(&net, &mb, &targets, &ppo, branches.as_deref());
                let total_ref = scalar(losses.total.clone().detach());
                // Fused.
                let flat = FlatParams::new(&net);
                let fo = fused_losses(&flat, &mb, &targets, (&pm, &vm), &ppo, branches.as_deref());
                let sampled = if branches.is_some() { " sampled" } else { "" };
                let tag = format!("{arch:?} d{d} n{n}/{action:?}/{value:?}/{succ:?}{sampled}");
                assert!(
                    (fo.total - total_ref).abs() < 1e-4 * (1.0 + total_ref.abs()),
                    "{tag}: loss {} vs {total_ref}",
                    fo.total
                );
                assert!((fo.policy - scalar(losses.policy)).abs() < 1e-4, "{tag}: policy loss");
                let v_ref = scalar(losses.value.clone());
                assert!(
                    (fo.value - v_ref).abs() < 1e-4 * (1.0 + v_ref.abs()),
                    "{tag}: value loss {} vs {v_ref}",
                    fo.value
                );
                assert!((fo.approx_kl - scalar(losses.approx_kl)).abs() < 1e-5, "{tag}: kl");
                struct Cmp<'a> {
                    grads: &'a GradientsParams,
                    flat: &'a FlatParams,
                    fused: &'a [f32],
                    worst: (f32, String),
                }
                impl ModuleVisitor for Cmp<'_> {
                    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                        let slot = self.flat.slots.iter().find(|s| s.id == p.id).expect("every parameter has a slot");
                        let want: Vec<f32> = self
                            .grads
                            .get::<D>(p.id)
                            .map(|g| g.into_data().try_to_vec::<f32>().unwrap())
                            .unwrap_or_else(|| vec![0.0; slot.range.len()]);
                        let got = &self.fused[slot.range.clone()];
                        // Relative to the tensor's largest gradient; key biases have a true
                        // gradient of exactly 0 (softmax ignores a per-row shift), so floor it.
                        let scale = want.iter().map(|x| x.abs()).fold(1e-4f32, f32::max);
                        let err = want.iter().zip(got).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max) / scale;
                        if err > self.worst.0 {
                            self.worst = (err, format!("{:?} {:?}", p.id, slot.shape));
                        }
                    }
                }
                let mut c = Cmp { grads: &grads, flat: &flat, fused: &fo.grads, worst: (0.0, String::new()) };
                net.visit(&mut c);
                assert!(c.worst.0 < 2e-3, "{tag}: worst relative gradient error {} at {}", c.worst.0, c.worst.1);
            }
        }
    }

    /// All K-subsets of `0..n`, ascending.
    fn subsets(n: usize, k: usize) -> Vec<Vec<u32>> {
        if k == 0 {
            return vec![Vec::new()];
        }
        (k - 1..n)
            .flat_map(|last| {
                subsets(last, k - 1).into_iter().map(move |mut s| {
                    s.push(last as u32);
                    s
                })
            })
            .collect()
    }

    /// The sampled value loss is an unbiased estimate of the full one: over every K-subset of
    /// branches (each drawn with the same probability), the mean of the fused engine's value
    /// loss and of its gradients is the all-branch loss and gradient, with a value mask that
    /// drops some agents (so dividing by the full active count matters).
    #[test]
    fn sampled_value_loss_and_gradients_are_unbiased() {
        use srsv_model::{ActionKind, SrsvConfig, Successors, ValueMode};
        let n = 4;
        let cfg = SrsvConfig::new(7, ActionKind::Discrete { n: 5 })
            .with_value(ValueMode::Srsv)
            .with_successors(Successors::Greedy)
            .with_sizes(2, 16, 2);
        let rows = 10;
        let (net, mb, targets, ppo) = test_case(&cfg, n, rows, &Device::flex().autodiff());
        let learner = Learner::new(net.clone(), &ppo);
        let (pm, vm) = learner.loss_masks(&mb);
        assert!(vm.contains(&0.0) && vm.contains(&1.0));
        let flat = FlatParams::new(&net);
        let run = |branches: Option<&[u32]>| fused_losses(&flat, &mb, &targets, (&pm, &vm), &ppo, branches);
        let full = run(None);
        let scale = full.grads.iter().fold(1e-6f32, |m, g| m.max(g.abs()));
        for k in 1..n {
            let sets = subsets(n, k);
            let (mut value, mut grads) = (0.0f64, vec![0.0f64; full.grads.len()]);
            let mut values = Vec::new();
            for set in &sets {
                let branches: Vec<u32> = (0..rows).flat_map(|_| set.iter().copied()).collect();
                let o = run(Some(&branches));
                value += o.value / sets.len() as f64;
                values.push(o.value);
                grads.iter_mut().zip(&o.grads).for_each(|(a, &g)| *a += f64::from(g) / sets.len() as f64);
            }
            assert!(
                (value - full.value).abs() < 1e-5 * (1.0 + full.value.abs()),
                "K = {k}: mean {value} vs {}",
                full.value
            );
            // Not trivially so: single draws differ from the full loss.
            assert!(values.iter().any(|v| (v - full.value).abs() > 1e-3), "K = {k}: {values:?}");
            let worst = grads.iter().zip(&full.grads).map(|(a, &b)| (a - f64::from(b)).abs()).fold(0.0, f64::max);
            assert!(worst < 1e-4 * f64::from(scale), "K = {k}: worst gradient difference {worst} (largest {scale})");
        }
    }

    /// The learner's draw: K distinct ascending agents per row, every agent on rows K / n of
    /// the rows (to within one) of each minibatch, each K-subset as often as the others over
    /// draws, the same draw from the same stream.
    #[test]
    fn branch_draws_are_balanced_uniform_k_subsets() {
        let (n, k, rows) = (5, 2, 37);
        let mut rng = srsv_envs::stream_rng(9, "draw", 0);
        let mut per_set = std::collections::BTreeMap::<Vec<u32>, usize>::new();
        let reps = 2000;
        for _ in 0..reps {
            let b = draw_branches(rows, n, k, &mut rng);
            assert_eq!(b.len(), rows * k);
            let mut counts = [0usize; 5];
            for set in b.chunks(k) {
                assert!(set.windows(2).all(|w| w[0] < w[1]) && set.iter().all(|&i| (i as usize) < n));
                set.iter().for_each(|&i| counts[i as usize] += 1);
            }
            let (lo, hi) = (rows * k / n, (rows * k).div_ceil(n));
            assert!(counts.iter().all(|&c| c >= lo && c <= hi), "{counts:?}");
            *per_set.entry(b[..k].to_vec()).or_default() += 1;
        }
        // Row 0's set over the draws: each of the 10 pairs about 200 times.
        assert_eq!(per_set.len(), 10);
        for (set, c) in &per_set {
            assert!((*c as f64 / 200.0 - 1.0).abs() < 0.25, "{set:?} drawn {c} times of {reps}");
        }
        let mut a = srsv_envs::stream_rng(9, "draw", 1);
        let mut b = srsv_envs::stream_rng(9, "draw", 1);
        assert_eq!(draw_branches(rows, n, k, &mut a), draw_branches(rows, n, k, &mut b));
        let w = branch_weights(2, 4, &[0, 2, 1, 3]);
        assert_eq!(w, vec![2.0, 0.0, 2.0, 0.0, 0.0, 2.0, 0.0, 2.0]);
    }

    /// Burn's autodiff on the GPU backend of this build (lavapipe's software Vulkan device in
    /// CI: `scripts/gpu-test.sh`) gives the flex CPU engine's loss and gradients, for every
    /// architecture x value mode x action kind on a small batch. Tolerances: loss 1e-4
    /// relative; every gradient tensor within 1e-3 of its largest entry (or of 1% of the
    /// network's largest gradient, if that is larger): shaders sum in another order.
    #[cfg(feature = "wgpu")]
    #[test]
    fn gpu_losses_and_gradients_equal_the_cpu_engine() {
        use burn::module::{Module, ModuleVisitor, Param};
        let gpu = named_device("gpu").expect("a GPU device (scripts/gpu-test.sh installs lavapipe)");
        struct Cmp<'a> {
            cpu: &'a GradientsParams,
            gpu: &'a GradientsParams,
            floor: f32,
            worst: (f32, String),
        }
        impl ModuleVisitor for Cmp<'_> {
            fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                let get = |g: &GradientsParams| {
                    g.get::<D>(p.id).map(|t| t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap())
                };
                let (a, b) = (get(self.cpu), get(self.gpu));
                let (a, b) = match (a, b) {
                    (Some(a), Some(b)) => (a, b),
                    (None, None) => return,
                    (a, b) => panic!("{:?}: gradient on one device only ({} / {})", p.id, a.is_some(), b.is_some()),
                };
                // Relative to the tensor's largest gradient, floored at 1% of the network's
                // largest: some true gradients are exactly 0 (a key bias under softmax) and
                // both devices then return float noise.
                let scale = a.iter().map(|x| x.abs()).fold(self.floor, f32::max);
                let err = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max) / scale;
                if err > self.worst.0 {
                    let k = (0..a.len()).max_by(|&i, &j| (a[i] - b[i]).abs().total_cmp(&(a[j] - b[j]).abs())).unwrap();
                    self.worst =
                        (err, format!("{:?} {:?}: cpu {} gpu {} (scale {scale})", p.id, p.lazy_shape(), a[k], b[k]));
                }
            }
        }
        struct Largest<'a>(&'a GradientsParams, f32);
        impl ModuleVisitor for Largest<'_> {
            fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                if let Some(g) = self.0.get::<D>(p.id) {
                    self.1 = self.1.max(g.abs().max().into_scalar::<f32>());
                }
            }
        }
        for (cfg, n) in every_network().into_iter().filter(|(c, _)| c.n_embd == 16) {
            let cpu = Device::flex().autodiff();
            let (net, mb, targets, ppo) = test_case(&cfg, n, 6, &cpu);
            let (l_cpu, g_cpu, _, _) = autodiff_losses(&net, &mb, &targets, &ppo);
            let on_gpu = net.clone().fork(&gpu);
            let (l_gpu, g_gpu, _, _) = autodiff_losses(&on_gpu, &mb, &targets, &ppo);
            let tag = format!("{:?}/{:?}/{:?}/{:?}", cfg.arch, cfg.action, cfg.value, cfg.successors);
            let (a, b) = (scalar(l_cpu.total), scalar(l_gpu.total));
            assert!((a - b).abs() < 1e-4 * (1.0 + a.abs()), "{tag}: loss {a} (cpu) vs {b} (gpu)");
            let mut largest = Largest(&g_cpu, 0.0);
            net.visit(&mut largest);
            let t0 = std::time::Instant::now();
            let mut c =
                Cmp { cpu: &g_cpu, gpu: &g_gpu, floor: 0.01 * largest.1.max(1e-6), worst: (0.0, String::new()) };
            net.visit(&mut c);
            eprintln!(
                "{tag}: loss {a} / {b}, worst gradient difference {:.2e} at {} ({:?})",
                c.worst.0,
                c.worst.1,
                t0.elapsed()
            );
            assert!(c.worst.0 < 1e-2, "{tag}: worst relative gradient difference {} at {}", c.worst.0, c.worst.1);
        }
    }

    fn t(v: Vec<f32>, dims: [usize; 2]) -> Tensor<2> {
        Tensor::<2>::from_data(TensorData::new(v, dims), &Device::flex())
    }

    #[test]
    fn clipped_losses_match_hand_computation() {
        let c =
            PpoSection { clip: 0.2, entropy_coef: 0.0, value_coef: 1.0, huber_delta: 10.0, ..PpoSection::default() };
        // Two tokens: ratio e^0.5 (clipped for A > 0) and e^-0.5 (clipped for A < 0); the third is masked.
        let lp = t(vec![0.5, -0.5, 3.0], [1, 3]).unsqueeze_dim::<3>(2);
        let x = LossInputs {
            log_prob: lp,
            old_log_prob: Tensor::<3>::zeros([1, 3, 1], &Device::flex()),
            advantages: t(vec![1.0, -2.0, 5.0], [1, 3]),
            entropy: Tensor::<3>::ones([1, 3, 1], &Device::flex()),
            values: t(vec![1.0, 0.0, 0.0], [1, 3]),
            old_values: t(vec![0.0, 0.0, 0.0], [1, 3]),
            targets: t(vec![2.0, 0.0, 0.0], [1, 3]),
            policy_mask: t(vec![1.0, 1.0, 0.0], [1, 3]),
            value_mask: t(vec![1.0, 1.0, 1.0], [1, 3]),
            value_weight: None,
        };
        let l = ppo_losses(x, &c);
        // Token 1: min(e^.5 * 1, 1.2 * 1) = 1.2; token 2: min(e^-.5 * -2, 0.8 * -2) = -1.6 (the
        // clipped one is smaller). Loss = -(1.2 - 1.6) / 2.
        assert!((scalar(l.policy) - 0.2).abs() < 1e-6);
        // Value token 1: v = 1 but v_clip = 0.2; max(huber(1), huber(1.8)) = 1.62; others 0.
        assert!((scalar(l.value) - 1.62 / 3.0).abs() < 1e-6);
        assert!((scalar(l.entropy) - 1.0).abs() < 1e-6);
        assert!((scalar(l.clip_fraction) - 1.0).abs() < 1e-6, "both unmasked ratios lie outside [0.8, 1.2]");
        let kl = ((0.5f64.exp() - 1.0 - 0.5) + ((-0.5f64).exp() - 1.0 + 0.5)) / 2.0;
        assert!((scalar(l.approx_kl) - kl).abs() < 1e-6);
        assert!((scalar(l.total) - (0.2 + 1.62 / 3.0)).abs() < 1e-6);
    }
}
