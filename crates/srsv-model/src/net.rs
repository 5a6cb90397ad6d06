//! The SrSv network and its teacher-forced training pass.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::TensorData;

use crate::arch::Network;
use crate::blocks::head::Head;
use crate::config::{ActionKind, SrsvConfig, Successors, ValueMode, branch_len};
use crate::decoder::{ActionEmbed, DecoderBlock};
use crate::encoder::Encoder;
use crate::error::ModelError;
use crate::heads::{categorical_logp_entropy, gaussian_logp_entropy, gaussian_std, mask_logits};
use crate::init::Init;
use crate::tree::{ActionSource, TokenTree};
use crate::value::{MatValueHead, ValueMlp};

/// Joint actions on the host, agent-major within a row.
#[derive(Clone, Copy, Debug)]
pub enum HostActions<'a> {
    /// `[rows * n]` indices.
    Discrete(&'a [u32]),
    /// `[rows * n * D]` raw actions.
    Continuous(&'a [f32]),
}

/// One teacher-forced batch: `rows` rows of `n` agents each, straight from the rollout buffer.
#[derive(Clone, Copy, Debug)]
pub struct TrainBatch<'a> {
    /// Rows (time step x env copy).
    pub rows: usize,
    /// Agents per row.
    pub n: usize,
    /// `[rows * n * obs_dim]`.
    pub obs: &'a [f32],
    /// The taken joint actions.
    pub actions: HostActions<'a>,
    /// `[rows * n * A]` availability (discrete envs).
    pub available: Option<&'a [bool]>,
    /// `[rows * n(n+1)/2 (* D)]` greedy branch actions (`srsv` + `greedy` only).
    pub branch: Option<HostActions<'a>>,
}

/// What the training pass returns, all with gradients.
#[derive(Debug)]
pub struct TrainOutputs {
    /// Log-prob of each taken action `[rows, n, W]` (W = 1 discrete, D continuous).
    pub log_prob: Tensor<3>,
    /// Entropy `[rows, n, W]`.
    pub entropy: Tensor<3>,
    /// Value of each agent `[rows, n]` (normalised scale).
    pub values: Tensor<2>,
}

/// Policy outputs of the main sequence (tests and tools).
#[derive(Debug)]
pub struct PolicyOutputs {
    /// Masked logits `[rows, n, A]` or Gaussian means `[rows, n, D]`.
    pub logits: Tensor<3>,
    /// Values `[rows, n]`.
    pub values: Tensor<2>,
}

/// The SrSv network: encoder, decoder, policy head and the configured value estimate.
#[derive(Module, Debug)]
pub struct SrsvNet {
    /// Observation encoder.
    pub encoder: Encoder,
    /// MAT's value head (`value = "mat"` only).
    pub mat_value: Option<MatValueHead>,
    /// Shifted-action embedding (architectures with a decoder).
    pub action_embed: Option<ActionEmbed>,
    /// Decoder blocks (none without a decoder).
    pub blocks: Vec<DecoderBlock>,
    /// Policy head on h_j (on ô^j without a decoder).
    pub policy_head: Head,
    /// SrSv's individual value MLP f_theta (SrSv modes only).
    pub value_mlp: Option<ValueMlp>,
    /// Pre-sigmoid std parameter (continuous actions only).
    pub std_param: Option<Param<Tensor<1>>>,
    /// The configuration the weights belong to.
    #[module(skip)]
    pub config: SrsvConfig,
}

impl SrsvNet {
    /// A freshly initialised network (MAT's init) drawn from `seed`.
    pub fn new(cfg: &SrsvConfig, seed: u64, device: &Device) -> Result<Self, ModelError> {
        cfg.validate()?;
        let mut init = Init::new(seed, device);
        let d = cfg.n_embd;
        let out = match cfg.action {
            ActionKind::Discrete { n } => n,
            ActionKind::Continuous { dim } => dim,
        };
        // Draw order (encoder, MAT head, action embedding, decoder, heads) is part of the
        // transformer's numbers: keep it.
        let network = Network::of(cfg.arch, cfg.n_block);
        let encoder = Encoder::new(&mut init, cfg.obs_dim, d, network.enc_blocks, cfg.n_head, network.enc_mixer);
        let mat_value = (cfg.value == ValueMode::Mat).then(|| MatValueHead::new(&mut init, d));
        let action_embed = network.decoder.map(|_| ActionEmbed::new(&mut init, cfg.action, d));
        let blocks = match &network.decoder {
            Some(spec) => (0..spec.blocks).map(|_| DecoderBlock::new(&mut init, d, cfg.n_head, spec)).collect(),
            None => Vec::new(),
        };
        let policy_head = Head::new(&mut init, d, out);
        let value_mlp = (cfg.value != ValueMode::Mat).then(|| ValueMlp::new(&mut init, d));
        let std_param = match cfg.action {
            ActionKind::Continuous { dim } => Some(init.constant(dim, cfg.std_init)),
            ActionKind::Discrete { .. } => None,
        };
        Ok(SrsvNet { encoder, mat_value, action_embed, blocks, policy_head, value_mlp, std_param, config: cfg.clone() })
    }

    /// The configuration.
    pub fn config(&self) -> &SrsvConfig {
        &self.config
    }

    /// The network's description.
    pub fn network(&self) -> Network {
        Network::of(self.config.arch, self.config.n_block)
    }

    fn embed(&self) -> &ActionEmbed {
        self.action_embed.as_ref().expect("only decoder architectures embed actions")
    }

    /// The device the parameters live on.
    pub fn device(&self) -> Device {
        self.encoder.obs_fc.weight.val().device()
    }

    /// Checks a batch's sizes against the config.
    fn check(&self, b: &TrainBatch<'_>) -> Result<(), ModelError> {
        let cfg = &self.config;
        let bad = |m: String| Err(ModelError::Input(m));
        let (rows, n) = (b.rows, b.n);
        if rows == 0 || n == 0 {
            return bad(format!("empty batch ({rows} rows x {n} agents)"));
        }
        if b.obs.len() != rows * n * cfg.obs_dim {
            return bad(format!(
                "obs has {} floats, expected {rows} x {n} x obs_dim {} (does the env match the model?)",
                b.obs.len(),
                cfg.obs_dim
            ));
        }
        let check_actions = |a: &HostActions<'_>, per_row: usize, what: &str| match (a, cfg.action) {
            (HostActions::Discrete(x), ActionKind::Discrete { n: na }) => {
                if x.len() != rows * per_row {
                    return Err(ModelError::Input(format!("{what}: {} indices, expected {}", x.len(), rows * per_row)));
                }
                match x.iter().find(|&&a| a as usize >= na) {
                    Some(a) => Err(ModelError::Input(format!("{what}: action {a} out of range 0..{na}"))),
                    None => Ok(()),
                }
            }
            (HostActions::Continuous(x), ActionKind::Continuous { dim }) => {
                if x.len() != rows * per_row * dim {
                    return Err(ModelError::Input(format!(
                        "{what}: {} floats, expected {}",
                        x.len(),
                        rows * per_row * dim
                    )));
                }
                Ok(())
            }
            _ => Err(ModelError::Input(format!("{what}: action kind does not match {:?}", cfg.action))),
        };
        check_actions(&b.actions, n, "actions")?;
        if cfg.needs_branches() {
            match &b.branch {
                Some(br) => check_actions(br, branch_len(n), "branch actions")?,
                None => return bad("value = \"srsv\" with greedy successors needs the branch actions".into()),
            }
        }
        if let (Some(av), ActionKind::Discrete { n: na }) = (b.available, cfg.action)
            && av.len() != rows * n * na
        {
            return bad(format!("available has {} flags, expected {}", av.len(), rows * n * na));
        }
        Ok(())
    }

    /// Embeds every token's action input `[rows, L, d]`.
    fn embed_tokens(&self, b: &TrainBatch<'_>, tree: &TokenTree, device: &Device) -> Tensor<3> {
        let (rows, n, l) = (b.rows, b.n, tree.len());
        let t = branch_len(n);
        match (b.actions, self.config.action) {
            (HostActions::Discrete(taken), ActionKind::Discrete { .. }) => {
                let branch = match b.branch {
                    Some(HostActions::Discrete(x)) => x,
                    _ => &[],
                };
                let mut idx = vec![0i32; rows * l];
                for r in 0..rows {
                    for (k, src) in tree.action.iter().enumerate() {
                        idx[r * l + k] = match *src {
                            ActionSource::Start => 0,
                            ActionSource::Taken(j) => taken[r * n + j] as i32 + 1,
                            ActionSource::Branch(q) => branch[r * t + q] as i32 + 1,
                        };
                    }
                }
                let idx = Tensor::<2, Int>::from_data(TensorData::new(idx, [rows, l]), device);
                self.embed().forward_discrete(idx)
            }
            (HostActions::Continuous(taken), ActionKind::Continuous { dim }) => {
                let branch = match b.branch {
                    Some(HostActions::Continuous(x)) => x,
                    _ => &[],
                };
                let mut x = vec![0.0f32; rows * l * dim];
                for r in 0..rows {
                    for (k, src) in tree.action.iter().enumerate() {
                        let from = match *src {
                            ActionSource::Start => continue,
                            ActionSource::Taken(j) => &taken[(r * n + j) * dim..(r * n + j + 1) * dim],
                            ActionSource::Branch(q) => &branch[(r * t + q) * dim..(r * t + q + 1) * dim],
                        };
                        x[(r * l + k) * dim..(r * l + k + 1) * dim].copy_from_slice(from);
                    }
                }
                self.embed().forward_continuous(Tensor::<3>::from_data(TensorData::new(x, [rows, l, dim]), device))
            }
            _ => unreachable!("checked by `check`"),
        }
    }

    /// Runs the decoder over a token tree.
    ///
    /// Returns the token embeddings h `[rows, L, d]` and, when `want_weights`, the SrSv value
    /// weights `[rows, L, L]`: the last block's cross-attention weights, or the uniform weights
    /// over each token's visible tokens when the fusion slot is not attention.
    fn decode_tree(
        &self,
        rep: Tensor<3>,
        x: Tensor<3>,
        tree: &TokenTree,
        device: &Device,
        want_weights: bool,
    ) -> (Tensor<3>, Option<Tensor<3>>) {
        let l = tree.len();
        let hidden = Tensor::<2, Bool>::from_data(TensorData::new(tree.hidden.clone(), [l, l]), device);
        let uniform = crate::blocks::mean_agg::uniform_weights(&tree.hidden, l, device);
        let gather = |t: Tensor<3>| {
            if l == tree.n {
                t // main tokens only: token j queries agent j
            } else {
                let q: Vec<i32> = tree.query.iter().map(|&a| a as i32).collect();
                t.select(1, Tensor::<1, Int>::from_data(TensorData::new(q, [l]), device))
            }
        };
        let rep_q = gather(rep.clone());
        let mut x = x;
        let mut weights = None;
        let last = self.blocks.len() - 1;
        for (bi, block) in self.blocks.iter().enumerate() {
            // Project each agent's ô once, then gather it for every token that queries it.
            let q_part = gather(block.fusion_query(rep.clone()));
            let (nx, w) = block.forward(x, rep_q.clone(), q_part, &hidden, &uniform, want_weights && bi == last);
            x = nx;
            weights = w.or(weights);
        }
        if want_weights && weights.is_none() {
            weights = Some(uniform.unsqueeze::<3>().expand([rep.dims()[0], l, l]));
        }
        (x, weights)
    }

    /// Runs encoder and decoder over `tree`: h `[rows, L, d]`, ô `[rows, n, d]`, and with
    /// `want_f` the individual values f `[rows, L]` and the last block's cross-attention
    /// weights `[rows, L, L]`.
    fn forward_tree(
        &self,
        b: &TrainBatch<'_>,
        tree: &TokenTree,
        want_f: bool,
    ) -> (Tensor<3>, Tensor<3>, Option<(Tensor<2>, Tensor<3>)>) {
        let cfg = &self.config;
        let device = self.device();
        let (rows, n) = (b.rows, b.n);
        let obs = Tensor::<3>::from_data(TensorData::new(b.obs.to_vec(), [rows, n, cfg.obs_dim]), &device);
        let rep = self.encoder.forward(obs);
        if self.blocks.is_empty() {
            // No decoder: the policy head reads ô, and only MAT's value head exists.
            return (rep.clone(), rep, None);
        }
        let x = self.embed_tokens(b, tree, &device);
        let (h, w) = self.decode_tree(rep.clone(), x, tree, &device, want_f);
        let fw = want_f.then(|| {
            let mlp = self.value_mlp.as_ref().expect("srsv modes have f_theta");
            // f of every token from its query agent's ô half and its own embedding.
            let l = tree.len();
            let obs_half = if l == n {
                mlp.obs_part(rep.clone())
            } else {
                let q: Vec<i32> = tree.query.iter().map(|&a| a as i32).collect();
                mlp.obs_part(rep.clone()).select(1, Tensor::<1, Int>::from_data(TensorData::new(q, [l]), &device))
            };
            (mlp.forward(obs_half, h.clone()), w.expect("weights were requested"))
        });
        (h, rep, fw)
    }

    /// Values and main-sequence embeddings for a batch: `(h_main [rows, n, d], values [rows, n])`.
    fn values_and_main(&self, b: &TrainBatch<'_>) -> (Tensor<3>, Tensor<2>) {
        let cfg = &self.config;
        let (rows, n, d) = (b.rows, b.n, cfg.n_embd);
        let tree = TokenTree::for_config(cfg, n);
        let (h, rep, fw) = self.forward_tree(b, &tree, cfg.value != ValueMode::Mat);
        let h_main = if tree.len() == n { h } else { h.slice([0..rows, 0..n, 0..d]) };
        let values = match (cfg.value, fw) {
            (ValueMode::Mat, _) => self.mat_value.as_ref().expect("mat mode has a value head").forward(rep),
            (ValueMode::SrsvPrefix, Some((f, w))) => {
                // Row i of the main pass holds w_{i, j<=i}.
                w.matmul(f.unsqueeze_dim::<3>(2)).squeeze_dim::<2>(2)
            }
            (ValueMode::Srsv, Some((f, w))) => {
                let app: Vec<i32> = tree.appended.iter().map(|&t| t as i32).collect();
                let rows_w = w.select(1, Tensor::<1, Int>::from_data(TensorData::new(app, [n]), &self.device()));
                rows_w.matmul(f.unsqueeze_dim::<3>(2)).squeeze_dim::<2>(2)
            }
            _ => unreachable!("srsv modes compute f"),
        };
        (h_main, values)
    }

    /// Reference for tests: agent `i`'s SrSv value from one plain causal decoder pass over the
    /// explicit sequence `S_i` (`b.actions`, one row) plus the appended token n+1 (query ô^i,
    /// action input the n-th action of `S_i`): `sum_j w_{n+1,j} f_j`.
    #[doc(hidden)]
    pub fn reference_sequence_value(&self, b: &TrainBatch<'_>, i: usize) -> Result<f32, ModelError> {
        if self.config.value == ValueMode::Mat || b.rows != 1 {
            return Err(ModelError::Input("the reference needs an SrSv mode and one row".into()));
        }
        let n = b.n;
        let mut action: Vec<ActionSource> =
            (0..n).map(|j| if j == 0 { ActionSource::Start } else { ActionSource::Taken(j - 1) }).collect();
        action.push(ActionSource::Taken(n - 1));
        let mut query: Vec<usize> = (0..n).collect();
        query.push(i);
        let l = n + 1;
        let tree = TokenTree::from_visibility(n, action, query, (1..=l).collect(), vec![0..0; l], vec![n], vec![i]);
        let plain = TrainBatch { branch: None, ..*b };
        let (_, _, fw) = self.forward_tree(&plain, &tree, true);
        let (f, w) = fw.expect("f requested");
        let row = w.slice([0..1, n..n + 1, 0..l]).reshape([l]);
        let v = row.mul(f.reshape([l])).sum();
        Ok(v.into_data().try_to_vec::<f32>().expect("f32")[0])
    }

    /// The teacher-forced training pass: log-probs and entropies of the taken actions and the
    /// per-agent values, with gradients.
    pub fn forward_train(&self, b: &TrainBatch<'_>) -> Result<TrainOutputs, ModelError> {
        self.check(b)?;
        let (h, values) = self.values_and_main(b);
        let device = self.device();
        let (rows, n) = (b.rows, b.n);
        let out = self.policy_head.forward(h);
        let (log_prob, entropy) = match (b.actions, self.config.action) {
            (HostActions::Discrete(a), ActionKind::Discrete { n: na }) => {
                let avail = b
                    .available
                    .map(|av| Tensor::<3, Bool>::from_data(TensorData::new(av.to_vec(), [rows, n, na]), &device));
                let idx: Vec<i32> = a.iter().map(|&x| x as i32).collect();
                let acts = Tensor::<2, Int>::from_data(TensorData::new(idx, [rows, n]), &device);
                let (lp, ent) = categorical_logp_entropy(mask_logits(out, avail), acts);
                (lp.unsqueeze_dim::<3>(2), ent.unsqueeze_dim::<3>(2))
            }
            (HostActions::Continuous(a), ActionKind::Continuous { dim }) => {
                let acts = Tensor::<3>::from_data(TensorData::new(a.to_vec(), [rows, n, dim]), &device);
                let sigma = gaussian_std(self.std_param.as_ref().expect("continuous has a std").val());
                gaussian_logp_entropy(out, sigma, acts)
            }
            _ => unreachable!("checked by `check`"),
        };
        Ok(TrainOutputs { log_prob, entropy, values })
    }

    /// Masked logits (or Gaussian means) of the main sequence and the values.
    pub fn forward_policy(&self, b: &TrainBatch<'_>) -> Result<PolicyOutputs, ModelError> {
        self.check(b)?;
        let (h, values) = self.values_and_main(b);
        let out = self.policy_head.forward(h);
        let logits = match (b.available, self.config.action) {
            (Some(av), ActionKind::Discrete { n: na }) => {
                let m = Tensor::<3, Bool>::from_data(TensorData::new(av.to_vec(), [b.rows, b.n, na]), &self.device());
                mask_logits(out, Some(m))
            }
            _ => out,
        };
        Ok(PolicyOutputs { logits, values })
    }

    /// Masked logits (or means) of the main sequence alone, without any value tokens.
    pub fn forward_policy_plain(&self, b: &TrainBatch<'_>) -> Result<Tensor<3>, ModelError> {
        let plain = TrainBatch { branch: None, ..*b };
        let (h, _, _) = self.forward_tree(&plain, &TokenTree::main(b.n), false);
        let out = self.policy_head.forward(h);
        Ok(match (b.available, self.config.action) {
            (Some(av), ActionKind::Discrete { n: na }) => {
                let m = Tensor::<3, Bool>::from_data(TensorData::new(av.to_vec(), [b.rows, b.n, na]), &self.device());
                mask_logits(out, Some(m))
            }
            _ => out,
        })
    }

    /// MAT's published rollout decode, for comparison: the encoder once, then for each agent i
    /// the whole decoder re-run on the full-length shifted sequence, keeping row i. Greedy
    /// (argmax / mean) actions; returns them as `HostActions` storage.
    pub fn decode_naive(&self, rows: usize, n: usize, obs: &[f32]) -> Result<Vec<f32>, ModelError> {
        let cfg = &self.config;
        let device = self.device();
        let w = cfg.action.width();
        let tree = TokenTree::main(n);
        let obs_t = Tensor::<3>::from_data(TensorData::new(obs.to_vec(), [rows, n, cfg.obs_dim]), &device);
        let rep = self.encoder.forward(obs_t);
        let mut acts = vec![0.0f32; rows * n * w];
        let mut disc = vec![0u32; rows * n];
        // Without a decoder every agent's output comes from one pass.
        let passes = if self.blocks.is_empty() { 1 } else { n };
        for i in 0..passes {
            let actions = match cfg.action {
                ActionKind::Discrete { .. } => HostActions::Discrete(&disc),
                ActionKind::Continuous { .. } => HostActions::Continuous(&acts),
            };
            let b = TrainBatch { rows, n, obs, actions, available: None, branch: None };
            let h = if self.blocks.is_empty() {
                rep.clone()
            } else {
                let x = self.embed_tokens(&b, &tree, &device);
                self.decode_tree(rep.clone(), x, &tree, &device, false).0
            };
            let out: Vec<f32> = self.policy_head.forward(h).into_data().try_to_vec::<f32>().expect("f32");
            let ow = out.len() / (rows * n);
            for (r, i) in (0..rows).flat_map(|r| (0..n).map(move |j| (r, j))).filter(|&(_, j)| passes == 1 || j == i) {
                let row = &out[(r * n + i) * ow..(r * n + i + 1) * ow];
                match cfg.action {
                    ActionKind::Discrete { .. } => {
                        disc[r * n + i] = (0..ow).fold(0, |b, j| if row[j] > row[b] { j } else { b }) as u32;
                    }
                    ActionKind::Continuous { .. } => acts[(r * n + i) * w..(r * n + i + 1) * w].copy_from_slice(row),
                }
            }
        }
        Ok(match cfg.action {
            ActionKind::Discrete { .. } => disc.iter().map(|&a| a as f32).collect(),
            ActionKind::Continuous { .. } => acts,
        })
    }

    /// Current sigma of each continuous action dimension.
    pub fn sigma(&self) -> Option<Vec<f32>> {
        self.std_param.as_ref().map(|p| gaussian_std(p.val()).into_data().try_to_vec::<f32>().expect("f32"))
    }
}

/// Tokens a training pass decodes at `n` agents for this config (for cost reports).
pub fn tokens_per_row(cfg: &SrsvConfig, n: usize) -> usize {
    match (cfg.value, cfg.successors) {
        (ValueMode::Srsv, Successors::Greedy) => n + branch_len(n),
        (ValueMode::Srsv, Successors::Taken) => 2 * n,
        _ => n,
    }
}
