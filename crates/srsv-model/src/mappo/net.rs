//! MAPPO's actor and critic as Burn modules, and their training pass (the autodiff reference).

use burn::module::Param;
use burn::nn::{LayerNorm, Linear};
use burn::prelude::*;
use burn::tensor::TensorData;
use burn::tensor::activation::{log_softmax, relu, sigmoid, tanh};

use super::{Activation, MappoConfig};
use crate::config::ActionKind;
use crate::error::ModelError;
use crate::heads::UNAVAILABLE_LOGIT;
use crate::init::Init;
use crate::net::HostActions;

/// `ln(2 pi) / 2`.
const HALF_LN_2PI: f32 = 0.918_938_5;

/// PyTorch's `GRUCell` (gates r, z, n in that order): `r = σ(W_ir x + b_ir + W_hr h + b_hr)`,
/// `z` likewise, `n = tanh(W_in x + b_in + r (W_hn h + b_hn))`, `h' = (1 - z) n + z h`.
#[derive(Module, Debug)]
pub struct GruCell {
    /// `x -> [r | z | n]` (`W_i*`, `b_i*`).
    pub input: Linear,
    /// `h -> [r | z | n]` (`W_h*`, `b_h*`).
    pub hidden: Linear,
}

impl GruCell {
    fn new(init: &mut Init, d: usize) -> Self {
        // MAPPO: orthogonal weights (gain 1) over each whole [3d, d] matrix, zero biases.
        GruCell { input: init.linear(d, 3 * d, 1.0, true), hidden: init.linear(d, 3 * d, 1.0, true) }
    }

    /// One step: `x`, `h` `[rows, d]` -> `h'` `[rows, d]`.
    pub fn step(&self, x: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        let gx = self.input.forward(x).chunk(3, 1);
        let gh = self.hidden.forward(h.clone()).chunk(3, 1);
        let r = sigmoid(gx[0].clone() + gh[0].clone());
        let z = sigmoid(gx[1].clone() + gh[1].clone());
        let n = tanh(gx[2].clone() + r * gh[2].clone());
        let one_minus_z = z.clone().neg().add_scalar(1.0);
        one_minus_z * n + z * h
    }
}

/// MAPPO's `MLPBase` (+ `RNNLayer`): input LayerNorm, `[Linear -> act -> LN] x layers`, then
/// optionally a GRU and a LayerNorm.
#[derive(Module, Debug)]
pub struct Trunk {
    /// LayerNorm of the raw input (`use_feature_normalization`).
    pub input_norm: LayerNorm,
    /// Hidden layers.
    pub linears: Vec<Linear>,
    /// The LayerNorm after each hidden layer's activation.
    pub norms: Vec<LayerNorm>,
    /// The recurrent cell (`rmappo`).
    pub gru: Option<GruCell>,
    /// The LayerNorm after the GRU.
    pub gru_norm: Option<LayerNorm>,
}

impl Trunk {
    fn new(init: &mut Init, d_in: usize, cfg: &MappoConfig) -> Self {
        let d = cfg.hidden;
        let input_norm = init.layer_norm(d_in);
        let mut linears = Vec::new();
        let mut norms = Vec::new();
        for k in 0..cfg.layers {
            linears.push(init.linear(if k == 0 { d_in } else { d }, d, cfg.activation.gain(), true));
            norms.push(init.layer_norm(d));
        }
        let gru = cfg.recurrent.then(|| GruCell::new(init, d));
        let gru_norm = cfg.recurrent.then(|| init.layer_norm(d));
        Trunk { input_norm, linears, norms, gru, gru_norm }
    }

    fn mlp(&self, x: Tensor<2>, act: Activation) -> Tensor<2> {
        let mut h = self.input_norm.forward(x);
        for (l, n) in self.linears.iter().zip(&self.norms) {
            let y = l.forward(h);
            let y = match act {
                Activation::Relu => relu(y),
                Activation::Tanh => tanh(y),
            };
            h = n.forward(y);
        }
        h
    }

    /// Features of `steps * seqs` time-major rows `x` `[rows, d_in]` (row `l * seqs + c` is step
    /// `l` of sequence `c`). With a GRU, each sequence starts from its row of `h0` `[seqs, d]`
    /// and `keep[row]` (0 or 1) multiplies the hidden state before the step (0: an episode starts).
    pub fn forward(
        &self,
        x: Tensor<2>,
        act: Activation,
        steps: usize,
        h0: Option<Tensor<2>>,
        keep: Option<Tensor<2>>,
    ) -> Tensor<2> {
        let feats = self.mlp(x, act);
        let (Some(gru), Some(norm)) = (&self.gru, &self.gru_norm) else { return feats };
        let [rows, d] = feats.dims();
        let seqs = rows / steps.max(1);
        let mut h = h0.expect("a recurrent trunk needs its initial hidden state");
        let keep = keep.expect("a recurrent trunk needs the reset masks");
        let mut outs = Vec::with_capacity(steps);
        for l in 0..steps {
            let x_l = feats.clone().slice([l * seqs..(l + 1) * seqs, 0..d]);
            let k_l = keep.clone().slice([l * seqs..(l + 1) * seqs, 0..1]);
            h = gru.step(x_l, h * k_l);
            outs.push(h.clone());
        }
        norm.forward(Tensor::cat(outs, 0))
    }
}

/// The policy: trunk on each agent's observation, then the action head.
#[derive(Module, Debug)]
pub struct Actor {
    /// Trunk on the observation.
    pub trunk: Trunk,
    /// Logits or Gaussian means.
    pub head: Linear,
    /// State-independent log-std (continuous actions).
    pub log_std: Option<Param<Tensor<1>>>,
}

/// The centralised critic: trunk on each agent's critic input, then `V_i`.
#[derive(Module, Debug)]
pub struct Critic {
    /// Trunk on the critic input.
    pub trunk: Trunk,
    /// `V_i`.
    pub head: Linear,
}

/// MAPPO's shared actor and centralised critic: two parameter groups with their own optimisers.
#[derive(Module, Debug)]
pub struct MappoNet {
    /// The actor.
    pub actor: Actor,
    /// The critic.
    pub critic: Critic,
    /// The configuration the weights belong to.
    #[module(skip)]
    pub config: MappoConfig,
}

/// One training batch of `steps * seqs` time-major rows (feed-forward: `steps = 1`).
#[derive(Clone, Copy, Debug)]
pub struct MappoBatch<'a> {
    /// Steps per sequence.
    pub steps: usize,
    /// Sequences (recurrent chunks; feed-forward: samples).
    pub seqs: usize,
    /// `[rows * obs_dim]`.
    pub obs: &'a [f32],
    /// `[rows * state_dim]`.
    pub states: &'a [f32],
    /// Taken actions, `[rows]` or `[rows * D]`.
    pub actions: HostActions<'a>,
    /// `[rows * A]` availability (discrete envs).
    pub available: Option<&'a [bool]>,
    /// `[rows]`: 0 where the hidden state is reset before the step (recurrent).
    pub keep: Option<&'a [f32]>,
    /// `[seqs * hidden]` actor hidden state at each sequence's start (recurrent).
    pub h0_actor: Option<&'a [f32]>,
    /// `[seqs * hidden]` critic hidden state at each sequence's start (recurrent).
    pub h0_critic: Option<&'a [f32]>,
}

impl MappoBatch<'_> {
    /// Rows (`steps * seqs`).
    pub fn rows(&self) -> usize {
        self.steps * self.seqs
    }
}

/// The training pass's outputs, all with gradients, `[rows]`.
#[derive(Debug)]
pub struct MappoOutputs {
    /// Log-prob of each taken action (summed over dimensions).
    pub log_prob: Tensor<1>,
    /// Entropy of each action distribution (summed over dimensions).
    pub entropy: Tensor<1>,
    /// Values (normalised scale).
    pub values: Tensor<1>,
}

impl MappoNet {
    /// A freshly initialised network (MAPPO's init) drawn from `seed`.
    pub fn new(cfg: &MappoConfig, seed: u64, device: &Device) -> Result<Self, ModelError> {
        cfg.validate()?;
        let mut init = Init::new(seed, device);
        let trunk = Trunk::new(&mut init, cfg.obs_dim, cfg);
        let head = init.linear(cfg.hidden, cfg.policy_out(), cfg.policy_gain, true);
        let log_std = match cfg.action {
            ActionKind::Continuous { dim } => Some(init.constant(dim, cfg.log_std_init)),
            ActionKind::Discrete { .. } => None,
        };
        let actor = Actor { trunk, head, log_std };
        let critic =
            Critic { trunk: Trunk::new(&mut init, cfg.state_dim, cfg), head: init.linear(cfg.hidden, 1, 1.0, true) };
        Ok(MappoNet { actor, critic, config: cfg.clone() })
    }

    /// The configuration.
    pub fn config(&self) -> &MappoConfig {
        &self.config
    }

    /// The device the parameters live on.
    pub fn device(&self) -> Device {
        self.actor.head.weight.val().device()
    }

    fn input(&self, data: &[f32], rows: usize, width: usize, what: &str) -> Result<Tensor<2>, ModelError> {
        if data.len() != rows * width {
            return Err(ModelError::Input(format!("{what}: {} values for {rows} rows of {width}", data.len())));
        }
        Ok(Tensor::<2>::from_data(TensorData::new(data.to_vec(), [rows, width]), &self.device()))
    }

    fn hidden0(&self, h: Option<&[f32]>, seqs: usize) -> Result<Option<Tensor<2>>, ModelError> {
        if !self.config.recurrent {
            return Ok(None);
        }
        let h = h.ok_or_else(|| ModelError::Input("a recurrent batch needs initial hidden states".into()))?;
        self.input(h, seqs, self.config.hidden, "initial hidden state").map(Some)
    }

    /// Log-probs, entropies and values of a batch (the taken actions under the current policy).
    pub fn forward_train(&self, b: &MappoBatch<'_>) -> Result<MappoOutputs, ModelError> {
        let c = &self.config;
        let rows = b.rows();
        let device = self.device();
        let keep = match (c.recurrent, b.keep) {
            (true, Some(k)) => Some(self.input(k, rows, 1, "reset masks")?),
            (true, None) => return Err(ModelError::Input("a recurrent batch needs reset masks".into())),
            (false, _) => None,
        };
        let obs = self.input(b.obs, rows, c.obs_dim, "observations")?;
        let feats =
            self.actor.trunk.forward(obs, c.activation, b.steps, self.hidden0(b.h0_actor, b.seqs)?, keep.clone());
        let out = self.actor.head.forward(feats);
        let (log_prob, entropy) = match (c.action, b.actions) {
            (ActionKind::Discrete { n }, HostActions::Discrete(a)) => {
                let logits = match b.available {
                    Some(av) => {
                        if av.len() != rows * n {
                            return Err(ModelError::Input(format!("availability: {} for {rows} x {n}", av.len())));
                        }
                        let m = Tensor::<2, Bool>::from_data(TensorData::new(av.to_vec(), [rows, n]), &device);
                        out.mask_fill(m.bool_not(), UNAVAILABLE_LOGIT)
                    }
                    None => out,
                };
                if a.len() != rows {
                    return Err(ModelError::Input(format!("{} actions for {rows} rows", a.len())));
                }
                let idx: Vec<i64> = a.iter().map(|&x| i64::from(x)).collect();
                let idx = Tensor::<2, Int>::from_data(TensorData::new(idx, [rows, 1]), &device);
                let logp_all = log_softmax(logits, 1);
                let logp = logp_all.clone().gather(1, idx).reshape([rows]);
                let ent = logp_all.clone().exp().mul(logp_all).sum_dim(1).reshape([rows]).neg();
                (logp, ent)
            }
            (ActionKind::Continuous { dim }, HostActions::Continuous(a)) => {
                let acts = self.input(a, rows, dim, "actions")?;
                let out = if c.mean_tanh { tanh(out) } else { out };
                let log_std = self.actor.log_std.as_ref().expect("continuous actions have a log-std").val();
                let ls = log_std.reshape([1, dim]).expand([rows, dim]);
                let z = (acts - out).div(ls.clone().exp());
                let logp =
                    (z.square().mul_scalar(-0.5) - ls.clone()).sum_dim(1).reshape([rows]) - HALF_LN_2PI * dim as f32;
                let ent = ls.add_scalar(0.5 + HALF_LN_2PI).sum_dim(1).reshape([rows]);
                (logp, ent)
            }
            _ => return Err(ModelError::Input("the actions do not match the action space".into())),
        };
        let states = self.input(b.states, rows, c.state_dim, "critic inputs")?;
        let vf = self.critic.trunk.forward(states, c.activation, b.steps, self.hidden0(b.h0_critic, b.seqs)?, keep);
        let values = self.critic.head.forward(vf).reshape([rows]);
        Ok(MappoOutputs { log_prob, entropy, values })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gru_cell_is_pytorchs() {
        // One unit, hand-set weights: r = σ(0.5 + 0.2), z = σ(-0.3 + 0.1), n = tanh(1.0 + r * 0.4).
        let device = Device::flex();
        let mut init = Init::new(0, &device);
        let mut cell = GruCell::new(&mut init, 1);
        let set = |l: &mut Linear, w: [f32; 3]| {
            l.weight = Param::from_tensor(Tensor::<2>::from_data(TensorData::new(w.to_vec(), [1, 3]), &device));
        };
        set(&mut cell.input, [0.5, -0.3, 1.0]);
        set(&mut cell.hidden, [0.2, 0.1, 0.4]);
        let one = Tensor::<2>::ones([1, 1], &device);
        let h = cell.step(one.clone(), one).into_scalar::<f32>();
        let s = |x: f32| 1.0 / (1.0 + (-x).exp());
        let (r, z) = (s(0.7), s(-0.2));
        let n = (1.0 + r * 0.4f32).tanh();
        assert!((h - ((1.0 - z) * n + z)).abs() < 1e-6, "{h}");
    }

    #[test]
    fn the_weight_count_is_the_models() {
        use burn::module::Module;
        for recurrent in [false, true] {
            for action in [ActionKind::Discrete { n: 5 }, ActionKind::Continuous { dim: 3 }] {
                let mut cfg = MappoConfig::new(7, 13, action);
                (cfg.recurrent, cfg.hidden, cfg.layers) = (recurrent, 16, 3);
                let net = MappoNet::new(&cfg, 0, &Device::flex()).unwrap();
                assert_eq!(cfg.weights(), net.num_params() as u64, "{recurrent} {action:?}");
            }
        }
    }
}
