//! The rollout path: KV-cached autoregressive decode on plain `f32` buffers.
//!
//! [`Inference`] reads the parameters of an [`SrsvNet`] into a flat arena of the fused training
//! pass's layout ([`FlatParams`], once after each PPO update) and decodes joint actions without
//! per-token tensor overhead: one fused step per token, batched over the rows of a chunk, with every
//! block's keys and values cached, so agent i costs one token pass instead of MAT's re-run of
//! the whole decoder. Rows are split into chunks of a fixed size that run in parallel; the split
//! does not depend on the thread count, so results do not either.
//!
//! With values requested, the same pass yields every value mode:
//! - `srsv` + `greedy`: after the main sequence, branch i continues greedily from a copy of
//!   the cached prefix `0..=i` (positions i+1..n-1, then the appended token at position n);
//!   the branches run in lock-step, every branch at position p in one batched token pass;
//! - `srsv` + `taken`: after the main sequence, one appended token per agent at position n;
//! - `srsv-prefix`: the last block's cross-attention row of each main token;
//! - `mat`: the encoder's value head.

use rand::{Rng, RngExt};
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

use crate::blocks::attention;
use crate::blocks::head;
use crate::blocks::mean_agg::{self, MeanCache};
use crate::blocks::{fusion_mlp, token_mlp};
use crate::config::{ActionKind, SrsvConfig, Successors, ValueMode, branch_len, branch_offset};
use crate::error::ModelError;
use crate::flat::{DecL, FlatParams, FuseL, MixL};
use crate::heads::UNAVAILABLE_LOGIT;
use crate::kernels::{axpy, dot, gelu_all};
use crate::net::SrsvNet;
use crate::prim::{lin_apply, lin_apply_into, ln_apply};

/// Rows decoded together; chunks run in parallel.
pub const CHUNK_ROWS: usize = 8;
/// Floats of one decoder cache of a group of greedy branches decoded together (16 MiB): all
/// branches of a chunk at once up to a few hundred agents, groups beyond.
const BRANCH_CACHE_FLOATS: usize = 1 << 22;

/// The per-agent part of a fusion slot that depends on ô only: the attention's query, the
/// MLP's ô half, or the mean aggregation's `W_s ô + b`.
fn query_part(w: &[f32], f: &FuseL, m: usize, rep: &[f32]) -> Vec<f32> {
    match f {
        FuseL::Attn(a) => lin_apply(w, &a.q, m, rep),
        FuseL::Mlp(f) => lin_apply(w, &f.fc_q, m, rep),
        FuseL::Mean(g) => lin_apply(w, &g.self_fc, m, rep),
    }
}

/// Decoded joint actions.
#[derive(Clone, Debug, PartialEq)]
pub enum ActionsOut {
    /// `[rows * k]` indices.
    Discrete(Vec<u32>),
    /// `[rows * k * D]` raw actions.
    Continuous(Vec<f32>),
}

/// What to decode.
#[derive(Clone, Copy, Debug)]
pub struct DecodeRequest<'a> {
    /// Rows (env copies).
    pub rows: usize,
    /// Agents per row.
    pub n: usize,
    /// `[rows * n * obs_dim]`.
    pub obs: &'a [f32],
    /// `[rows * n * A]` availability (discrete).
    pub available: Option<&'a [bool]>,
    /// Take the argmax / mean instead of sampling.
    pub greedy: bool,
    /// Also compute the values (and the greedy branches they need).
    pub values: bool,
    /// Also return the main sequence's masked logits / means (tests and tools).
    pub keep_logits: bool,
}

/// The result of a decode.
#[derive(Clone, Debug, PartialEq)]
pub struct Decoded {
    /// Joint actions `[rows * n (* D)]`.
    pub actions: ActionsOut,
    /// Log-prob of each action `[rows * n * W]` (W = 1 discrete, D continuous).
    pub log_prob: Vec<f32>,
    /// Values `[rows * n]` (empty unless requested).
    pub values: Vec<f32>,
    /// Greedy branch actions `[rows * n(n+1)/2 (* D)]` (`srsv` + `greedy` with values).
    pub branch: Option<ActionsOut>,
    /// Masked logits / means `[rows * n * out]` (with `keep_logits`).
    pub logits: Vec<f32>,
}

/// The decode engine of an [`SrsvNet`]: its parameters in the flat arena the fused training
/// pass reads ([`FlatParams`]), walked by the KV-cached token step.
#[derive(Clone, Debug)]
pub struct Inference {
    p: FlatParams,
    /// The Gaussian policy's std (continuous actions).
    sigma: Option<Vec<f32>>,
    /// [`BRANCH_CACHE_FLOATS`] (tests set it lower to split the branches into groups).
    branch_cache_floats: usize,
}

/// Per-chunk decode state.
struct Chunk {
    r: usize,
    n: usize,
    d: usize,
    cap: usize,
    rep: Vec<f32>,
    q_cross: Vec<Vec<f32>>,
    v_obs: Vec<f32>,
    /// Per block: the self slot's keys/values (attention) or running sums (mean).
    k_self: Vec<Vec<f32>>,
    v_self: Vec<Vec<f32>>,
    mean_self: Vec<Option<MeanCache>>,
    /// Per block: the fusion slot's keys/values (attention) or running sums (mean).
    k_cross: Vec<Vec<f32>>,
    v_cross: Vec<Vec<f32>>,
    mean_cross: Vec<Option<MeanCache>>,
    /// f_theta at each cache position `[r * cap]`.
    f: Vec<f32>,
}

impl Inference {
    /// Reads the parameters of `net` into a flat arena.
    pub fn new(net: &SrsvNet) -> Self {
        Inference { p: FlatParams::new(net), sigma: net.sigma(), branch_cache_floats: BRANCH_CACHE_FLOATS }
    }

    /// Decodes the greedy branches in groups whose caches hold at most `floats` floats
    /// (tests: the grouped decode equals the ungrouped one).
    #[doc(hidden)]
    pub fn with_branch_cache_floats(mut self, floats: usize) -> Self {
        self.branch_cache_floats = floats;
        self
    }

    /// The configuration.
    pub fn config(&self) -> &SrsvConfig {
        &self.p.cfg
    }

    fn out_width(&self) -> usize {
        match self.p.cfg.action {
            ActionKind::Discrete { n } => n,
            ActionKind::Continuous { dim } => dim,
        }
    }

    /// Decodes one joint action per row; `rngs[r]` drives row r's sampling.
    pub fn decode<R: Rng + Send>(&self, req: &DecodeRequest<'_>, rngs: &mut [R]) -> Result<Decoded, ModelError> {
        let (rows, n) = (req.rows, req.n);
        let cfg = &self.p.cfg;
        if rows == 0 || n == 0 {
            return Err(ModelError::Input(format!("empty decode ({rows} rows x {n} agents)")));
        }
        if req.obs.len() != rows * n * cfg.obs_dim {
            return Err(ModelError::Input(format!(
                "obs has {} floats, expected {rows} x {n} x obs_dim {}",
                req.obs.len(),
                cfg.obs_dim
            )));
        }
        if rngs.len() != rows {
            return Err(ModelError::Input(format!("{} generators for {rows} rows", rngs.len())));
        }
        if let (Some(av), ActionKind::Discrete { n: na }) = (req.available, cfg.action) {
            if av.len() != rows * n * na {
                return Err(ModelError::Input(format!("available has {} flags, expected {}", av.len(), rows * n * na)));
            }
            if let Some(k) = av.chunks(na).position(|a| !a.iter().any(|&x| x)) {
                return Err(ModelError::Input(format!("row {} agent {} has no available action", k / n, k % n)));
            }
        }
        let w = cfg.action.width();
        let t = branch_len(n);
        let branches = req.values && cfg.needs_branches();
        let obs_w = n * cfg.obs_dim;
        let av_w = n * self.out_width();
        let parts: Vec<ChunkOut> = rngs
            .par_chunks_mut(CHUNK_ROWS)
            .enumerate()
            .map(|(c, rng)| {
                let r0 = c * CHUNK_ROWS;
                let r = rng.len();
                let obs = &req.obs[r0 * obs_w..(r0 + r) * obs_w];
                let av = match (req.available, cfg.action) {
                    (Some(a), ActionKind::Discrete { .. }) => Some(&a[r0 * av_w..(r0 + r) * av_w]),
                    _ => None,
                };
                self.decode_chunk(r, n, obs, av, req, rng)
            })
            .collect();
        let mut out = Decoded {
            actions: match cfg.action {
                ActionKind::Discrete { .. } => ActionsOut::Discrete(Vec::with_capacity(rows * n)),
                ActionKind::Continuous { .. } => ActionsOut::Continuous(Vec::with_capacity(rows * n * w)),
            },
            log_prob: Vec::with_capacity(rows * n * w),
            values: Vec::new(),
            branch: branches.then(|| match cfg.action {
                ActionKind::Discrete { .. } => ActionsOut::Discrete(Vec::with_capacity(rows * t)),
                ActionKind::Continuous { .. } => ActionsOut::Continuous(Vec::with_capacity(rows * t * w)),
            }),
            logits: Vec::new(),
        };
        for p in parts {
            match (&mut out.actions, p.actions) {
                (ActionsOut::Discrete(a), ActionsOut::Discrete(b)) => a.extend(b),
                (ActionsOut::Continuous(a), ActionsOut::Continuous(b)) => a.extend(b),
                _ => unreachable!(),
            }
            match (&mut out.branch, p.branch) {
                (Some(ActionsOut::Discrete(a)), Some(ActionsOut::Discrete(b))) => a.extend(b),
                (Some(ActionsOut::Continuous(a)), Some(ActionsOut::Continuous(b))) => a.extend(b),
                _ => {}
            }
            out.log_prob.extend(p.log_prob);
            out.values.extend(p.values);
            out.logits.extend(p.logits);
        }
        Ok(out)
    }

    /// The encoder over `r * n` tokens: ô `[r * n * d]`.
    fn encode(&self, r: usize, n: usize, obs: &[f32]) -> Vec<f32> {
        let d = self.p.cfg.n_embd;
        let m = r * n;
        let (w, l) = (&self.p.data[..], &self.p.layout);
        let mut x = obs.to_vec();
        ln_apply(w, &l.obs_ln, &mut x);
        let mut h = lin_apply(w, &l.obs_fc, m, &x);
        gelu_all(&mut h);
        ln_apply(w, &l.emb_ln, &mut h);
        for b in &l.enc {
            let a = match &b.mix {
                MixL::Attn(attn) => attention::attend_all(w, attn, self.p.cfg.n_head, r, n, d, &h),
                MixL::Mlp(t) => {
                    let mut a = vec![0.0; m * d];
                    token_mlp::decode_into(w, t, m, &h, &mut a);
                    a
                }
                MixL::Mean(g) => mean_agg::decode_all(w, g, r, n, &h),
            };
            axpy(1.0, &a, &mut h);
            ln_apply(w, &b.ln1, &mut h);
            let mut f = lin_apply(w, &b.fc1, m, &h);
            gelu_all(&mut f);
            let f2 = lin_apply(w, &b.fc2, m, &f);
            axpy(1.0, &f2, &mut h);
            ln_apply(w, &b.ln2, &mut h);
        }
        h
    }

    /// Embeds one action token per row into `x` `[r * d]`.
    fn embed(&self, r: usize, input: &TokenInput<'_>, x: &mut [f32]) {
        let d = self.p.cfg.n_embd;
        let (w, l) = (&self.p.data[..], &self.p.layout);
        let (act, act_ln) = (l.act.as_ref().expect("decoder"), l.act_ln.as_ref().expect("decoder"));
        let table = &w[act.w.clone()];
        match (input, self.p.cfg.action) {
            (TokenInput::Start, ActionKind::Discrete { .. }) => {
                for row in x.chunks_mut(d) {
                    row.copy_from_slice(&table[..d]);
                }
            }
            (TokenInput::Discrete(a), ActionKind::Discrete { .. }) => {
                for (row, &a) in x.chunks_mut(d).zip(a.iter()) {
                    let i = a as usize + 1;
                    row.copy_from_slice(&table[i * d..(i + 1) * d]);
                }
            }
            (TokenInput::Start, ActionKind::Continuous { dim }) => {
                let zeros = vec![0.0; r * dim];
                lin_apply_into(w, act, r, &zeros, x);
            }
            (TokenInput::Continuous(a), ActionKind::Continuous { .. }) => lin_apply_into(w, act, r, a, x),
            _ => unreachable!("token input matches the action kind"),
        }
        gelu_all(x);
        ln_apply(w, act_ln, x);
    }

    /// One decoder token for every row of the chunk at cache position `pos`; row `row` queries
    /// the encoder row `q[row]` (`source row * n + agent` of `rep`, `q_cross`); it sees
    /// positions `0..=pos`. `x` `[r * d]` holds the embedded action on entry and h on exit.
    /// With `weights`, writes the last block's cross-attention weights `[r * (pos + 1)]`.
    fn token(&self, ch: &mut Chunk, pos: usize, qi: &[usize], x: &mut [f32], mut weights: Option<&mut [f32]>) {
        let (r, d, cap) = (qi.len(), ch.d, ch.cap);
        let (w, l) = (&self.p.data[..], &self.p.layout);
        let heads = self.p.cfg.n_head;
        let last = l.dec.len() - 1;
        let mut q = vec![0.0; r * d];
        let mut kv = vec![0.0; r * d];
        let mut ctx = vec![0.0; r * d];
        let mut a = vec![0.0; r * d];
        for (bi, b) in l.dec.iter().enumerate() {
            // Self slot over the action stream (causal).
            match &b.mix {
                MixL::Attn(sa) => {
                    lin_apply_into(w, &sa.q, r, x, &mut q);
                    lin_apply_into(w, &sa.k, r, x, &mut kv);
                    for row in 0..r {
                        ch.k_self[bi][(row * cap + pos) * d..(row * cap + pos + 1) * d]
                            .copy_from_slice(&kv[row * d..(row + 1) * d]);
                    }
                    lin_apply_into(w, &sa.v, r, x, &mut kv);
                    for row in 0..r {
                        ch.v_self[bi][(row * cap + pos) * d..(row * cap + pos + 1) * d]
                            .copy_from_slice(&kv[row * d..(row + 1) * d]);
                    }
                    for row in 0..r {
                        let kc = &ch.k_self[bi][row * cap * d..(row * cap + pos + 1) * d];
                        let vc = &ch.v_self[bi][row * cap * d..(row * cap + pos + 1) * d];
                        attention::attend_cached(
                            &q[row * d..(row + 1) * d],
                            kc,
                            vc,
                            pos + 1,
                            heads,
                            &mut ctx[row * d..(row + 1) * d],
                            None,
                        );
                    }
                    lin_apply_into(w, &sa.o, r, &ctx, &mut a);
                }
                MixL::Mlp(t) => token_mlp::decode_into(w, t, r, x, &mut a),
                MixL::Mean(g) => {
                    let cache = ch.mean_self[bi].as_mut().expect("mean cache");
                    mean_agg::decode_self_into(w, g, cache, pos, x, &mut a);
                }
            }
            axpy(1.0, &a, x);
            ln_apply(w, &b.ln1, x);
            // Fusion slot: query and residual ô of the query agent, the stream as keys.
            let want_w = bi == last && weights.is_some();
            match &b.fuse {
                FuseL::Attn(ca) => {
                    lin_apply_into(w, &ca.k, r, x, &mut kv);
                    for row in 0..r {
                        ch.k_cross[bi][(row * cap + pos) * d..(row * cap + pos + 1) * d]
                            .copy_from_slice(&kv[row * d..(row + 1) * d]);
                    }
                    lin_apply_into(w, &ca.v, r, x, &mut kv);
                    for row in 0..r {
                        ch.v_cross[bi][(row * cap + pos) * d..(row * cap + pos + 1) * d]
                            .copy_from_slice(&kv[row * d..(row + 1) * d]);
                    }
                    for row in 0..r {
                        let qa = &ch.q_cross[bi][qi[row] * d..(qi[row] + 1) * d];
                        let kc = &ch.k_cross[bi][row * cap * d..(row * cap + pos + 1) * d];
                        let vc = &ch.v_cross[bi][row * cap * d..(row * cap + pos + 1) * d];
                        let wout = match (&mut weights, want_w) {
                            (Some(ws), true) => Some(&mut ws[row * (pos + 1)..(row + 1) * (pos + 1)]),
                            _ => None,
                        };
                        attention::attend_cached(qa, kc, vc, pos + 1, heads, &mut ctx[row * d..(row + 1) * d], wout);
                    }
                    lin_apply_into(w, &ca.o, r, &ctx, &mut a);
                }
                FuseL::Mlp(f) => fusion_mlp::decode_into(w, f, x, &ch.q_cross[bi], qi, &mut a),
                FuseL::Mean(g) => {
                    let cache = ch.mean_cross[bi].as_mut().expect("mean cache");
                    mean_agg::decode_fusion_into(w, g, cache, pos, x, &ch.q_cross[bi], qi, &mut a);
                }
            }
            if want_w && !matches!(b.fuse, FuseL::Attn(_)) {
                // Uniform value weights over the visible positions 0..=pos.
                if let Some(ws) = weights.as_deref_mut() {
                    ws[..r * (pos + 1)].fill(1.0 / (pos + 1) as f32);
                }
            }
            for row in 0..r {
                let rep = &ch.rep[qi[row] * d..(qi[row] + 1) * d];
                for ((xv, av), rv) in x[row * d..(row + 1) * d].iter_mut().zip(&a[row * d..(row + 1) * d]).zip(rep) {
                    *xv = rv + av;
                }
            }
            ln_apply(w, &b.ln2, x);
            // MLP.
            let mut hid = lin_apply(w, &b.fc1, r, x);
            gelu_all(&mut hid);
            lin_apply_into(w, &b.fc2, r, &hid, &mut a);
            axpy(1.0, &a, x);
            ln_apply(w, &b.ln3, x);
        }
    }

    /// f_theta for every row: `f[row * cap + pos] = f([ô^q[row]; h_row])`.
    fn f_value(&self, ch: &mut Chunk, pos: usize, q: &[usize], h: &[f32]) {
        let w = &self.p.data[..];
        let v = self.p.layout.value.as_ref().expect("srsv modes have f_theta");
        let (r, d, cap) = (q.len(), ch.d, ch.cap);
        let mut z = lin_apply(w, &v.emb, r, h);
        for row in 0..r {
            axpy(1.0, &ch.v_obs[q[row] * d..(q[row] + 1) * d], &mut z[row * d..(row + 1) * d]);
        }
        gelu_all(&mut z);
        ln_apply(w, &v.ln, &mut z);
        let out = lin_apply(w, &v.out, r, &z);
        for row in 0..r {
            ch.f[row * cap + pos] = out[row];
        }
    }

    fn decode_chunk<R: Rng>(
        &self,
        r: usize,
        n: usize,
        obs: &[f32],
        available: Option<&[bool]>,
        req: &DecodeRequest<'_>,
        rngs: &mut [R],
    ) -> ChunkOut {
        let cfg = &self.p.cfg;
        let d = cfg.n_embd;
        let cap = n + 1;
        let (arena, l) = (&self.p.data[..], &self.p.layout);
        let rep = self.encode(r, n, obs);
        if l.dec.is_empty() {
            return self.decode_parallel(r, n, rep, available, req, rngs);
        }
        let q_cross = l.dec.iter().map(|b| query_part(arena, &b.fuse, r * n, &rep)).collect();
        let srsv_values = req.values && cfg.value != ValueMode::Mat;
        let v_obs = if srsv_values {
            lin_apply(arena, &l.value.as_ref().expect("f_theta").obs, r * n, &rep)
        } else {
            Vec::new()
        };
        // Keys/values where a slot attends, running sums where it averages.
        let kv_cache = |attn: &dyn Fn(&DecL) -> bool| {
            l.dec.iter().map(|b| if attn(b) { vec![0.0f32; r * cap * d] } else { Vec::new() }).collect::<Vec<_>>()
        };
        let self_attn = |b: &DecL| matches!(b.mix, MixL::Attn(_));
        let cross_attn = |b: &DecL| matches!(b.fuse, FuseL::Attn(_));
        let mean_self =
            l.dec.iter().map(|b| matches!(b.mix, MixL::Mean(_)).then(|| MeanCache::new(r, cap, d))).collect();
        let mean_cross =
            l.dec.iter().map(|b| matches!(b.fuse, FuseL::Mean(_)).then(|| MeanCache::new(r, cap, d))).collect();
        let mut ch = Chunk {
            r,
            n,
            d,
            cap,
            q_cross,
            v_obs,
            k_self: kv_cache(&self_attn),
            v_self: kv_cache(&self_attn),
            mean_self,
            k_cross: kv_cache(&cross_attn),
            v_cross: kv_cache(&cross_attn),
            mean_cross,
            f: vec![0.0; r * cap],
            rep,
        };
        let na = self.out_width();
        let w = cfg.action.width();
        let t_len = branch_len(n);
        let mut out = ChunkOut::new(cfg.action, r, n, req, cfg.needs_branches());
        if req.values && cfg.value == ValueMode::Mat {
            let v = head::decode(arena, l.mat_value.as_ref().expect("mat head"), r * n, &ch.rep);
            out.values.copy_from_slice(&v);
        }
        let mut x = vec![0.0; r * d];
        let mut wts = vec![0.0; r * cap];
        let mut prev = Prev::Start;
        let greedy_values = srsv_values && cfg.needs_branches();
        // The masked logits of each main token (the first action of its greedy branch).
        let mut main_logits: Vec<Vec<f32>> = Vec::new();
        let at = |agent: usize| (0..r).map(|row| row * n + agent).collect::<Vec<usize>>();
        for t in 0..n {
            self.embed(r, &prev.input(), &mut x);
            let want_w = srsv_values && cfg.value == ValueMode::SrsvPrefix;
            let qt = at(t);
            self.token(&mut ch, t, &qt, &mut x, want_w.then(|| &mut wts[..r * (t + 1)]));
            if srsv_values {
                self.f_value(&mut ch, t, &qt, &x);
            }
            let mut logits = head::decode(arena, &l.policy, r, &x);
            let av_t = |row: usize| available.map(|a| &a[(row * n + t) * na..(row * n + t + 1) * na]);
            if let ActionKind::Discrete { .. } = cfg.action {
                for row in 0..r {
                    if let Some(m) = av_t(row) {
                        mask(&mut logits[row * na..(row + 1) * na], m);
                    }
                }
            }
            if req.keep_logits {
                for row in 0..r {
                    out.logits[(row * n + t) * na..(row * n + t + 1) * na]
                        .copy_from_slice(&logits[row * na..(row + 1) * na]);
                }
            }
            // Pick agent t's action in every row.
            let mut chosen_d = vec![0u32; r];
            let mut chosen_c = vec![0.0f32; r * w];
            for row in 0..r {
                let lg = &logits[row * na..(row + 1) * na];
                match cfg.action {
                    ActionKind::Discrete { .. } => {
                        let (a, lp) = pick_discrete(lg, req.greedy, &mut rngs[row]);
                        chosen_d[row] = a;
                        out.set_discrete(row, t, a, lp);
                    }
                    ActionKind::Continuous { dim } => {
                        let sigma = self.sigma.as_ref().expect("continuous sigma");
                        let a = &mut chosen_c[row * dim..(row + 1) * dim];
                        for k in 0..dim {
                            let eps: f32 = if req.greedy { 0.0 } else { StandardNormal.sample(&mut rngs[row]) };
                            a[k] = lg[k] + sigma[k] * eps;
                        }
                        let lp: Vec<f32> = (0..dim).map(|k| gauss_logp(a[k], lg[k], sigma[k])).collect();
                        out.set_continuous(row, t, a, &lp);
                    }
                }
            }
            if srsv_values && cfg.value == ValueMode::SrsvPrefix {
                for row in 0..r {
                    let ws = &wts[row * (t + 1)..(row + 1) * (t + 1)];
                    out.values[row * n + t] = dot(ws, &ch.f[row * cap..row * cap + t + 1]);
                }
            }
            if greedy_values {
                main_logits.push(logits);
            }
            prev = match cfg.action {
                ActionKind::Discrete { .. } => Prev::Discrete(chosen_d),
                ActionKind::Continuous { .. } => Prev::Continuous(chosen_c),
            };
        }
        if greedy_values {
            self.branches(&ch, &main_logits, available, &mut out, t_len);
        } else if srsv_values && cfg.value == ValueMode::Srsv && cfg.successors == Successors::Taken {
            // Appended token per agent at position n, reading a^n; it sees 0..n-1 and itself.
            for i in 0..n {
                self.embed(r, &prev.input(), &mut x);
                let qi = at(i);
                self.token(&mut ch, n, &qi, &mut x, Some(&mut wts[..r * cap]));
                self.f_value(&mut ch, n, &qi, &x);
                for row in 0..r {
                    out.values[row * n + i] = dot(&wts[row * cap..(row + 1) * cap], &ch.f[row * cap..(row + 1) * cap]);
                }
            }
        }
        out
    }

    /// Architectures without a decoder: every agent's action from ô^i in one pass, sampled
    /// independently (in agent order within a row, so a row's draws do not depend on the chunk).
    fn decode_parallel<R: Rng>(
        &self,
        r: usize,
        n: usize,
        rep: Vec<f32>,
        available: Option<&[bool]>,
        req: &DecodeRequest<'_>,
        rngs: &mut [R],
    ) -> ChunkOut {
        let cfg = &self.p.cfg;
        let na = self.out_width();
        let mut out = ChunkOut::new(cfg.action, r, n, req, false);
        if req.values {
            let mat_value = self.p.layout.mat_value.as_ref().expect("checked: only MAT's value head without a decoder");
            let v = head::decode(&self.p.data, mat_value, r * n, &rep);
            out.values.copy_from_slice(&v);
        }
        let mut logits = head::decode(&self.p.data, &self.p.layout.policy, r * n, &rep);
        if let (Some(av), ActionKind::Discrete { .. }) = (available, cfg.action) {
            for (lg, m) in logits.chunks_mut(na).zip(av.chunks(na)) {
                mask(lg, m);
            }
        }
        if req.keep_logits {
            out.logits.copy_from_slice(&logits);
        }
        for row in 0..r {
            for t in 0..n {
                let lg = &logits[(row * n + t) * na..(row * n + t + 1) * na];
                match cfg.action {
                    ActionKind::Discrete { .. } => {
                        let (a, lp) = pick_discrete(lg, req.greedy, &mut rngs[row]);
                        out.set_discrete(row, t, a, lp);
                    }
                    ActionKind::Continuous { dim } => {
                        let sigma = self.sigma.as_ref().expect("continuous sigma");
                        let mut a = vec![0.0f32; dim];
                        for k in 0..dim {
                            let eps: f32 = if req.greedy { 0.0 } else { StandardNormal.sample(&mut rngs[row]) };
                            a[k] = lg[k] + sigma[k] * eps;
                        }
                        let lp: Vec<f32> = (0..dim).map(|k| gauss_logp(a[k], lg[k], sigma[k])).collect();
                        out.set_continuous(row, t, &a, &lp);
                    }
                }
            }
        }
        out
    }

    /// Every greedy branch of a decoded chunk, in lock-step. Branch i continues the main
    /// prefix `0..=i` of its row greedily over positions i+1..n-1, then its appended token at
    /// position n (query ô^i) gives V^i. The branches are independent (each reads the shared
    /// prefix and its own tokens), so all that reach position p run it together: the dense
    /// layers see up to r * n rows at once instead of r per branch token. Branches go in
    /// groups `i0..i1` whose caches fit [`BRANCH_CACHE_FLOATS`] (all of them up to hundreds of
    /// agents); virtual row `v = (i - i0) * r + row` holds branch i of `row`, so the branches
    /// at position p are the first (min(p, i1) - i0) * r virtual rows, and each starts with a
    /// copy of its row's cached prefix.
    fn branches(
        &self,
        main: &Chunk,
        logits: &[Vec<f32>],
        available: Option<&[bool]>,
        out: &mut ChunkOut,
        t_len: usize,
    ) {
        let (r, n, cap) = (main.r, main.n, main.cap);
        let group = (self.branch_cache_floats / (r * cap * main.d).max(1)).clamp(1, n);
        for i0 in (0..n).step_by(group) {
            self.branch_group(main, i0..(i0 + group).min(n), logits, available, out, t_len);
        }
    }

    /// The greedy branches `ib` of [`Inference::branches`].
    fn branch_group(
        &self,
        main: &Chunk,
        ib: std::ops::Range<usize>,
        logits: &[Vec<f32>],
        available: Option<&[bool]>,
        out: &mut ChunkOut,
        t_len: usize,
    ) {
        let cfg = &self.p.cfg;
        let (r, n, d, cap) = (main.r, main.n, main.d, main.cap);
        let (i0, g) = (ib.start, ib.len());
        let na = self.out_width();
        let w = cfg.action.width();
        let prefixes = |src: &[f32], per: usize| branch_prefixes(src, r, ib.clone(), cap, per);
        let caches =
            |c: &[Vec<f32>]| c.iter().map(|x| if x.is_empty() { Vec::new() } else { prefixes(x, d) }).collect();
        let means = |m: &[Option<MeanCache>]| {
            m.iter().map(|c| c.as_ref().map(|c| MeanCache::from_sums(prefixes(c.sums(), d), cap, d))).collect()
        };
        let mut vc = Chunk {
            r: r * g,
            n,
            d,
            cap,
            k_self: caches(&main.k_self),
            v_self: caches(&main.v_self),
            mean_self: means(&main.mean_self),
            k_cross: caches(&main.k_cross),
            v_cross: caches(&main.v_cross),
            mean_cross: means(&main.mean_cross),
            f: prefixes(&main.f, 1),
            rep: main.rep.clone(),
            q_cross: main.q_cross.clone(),
            v_obs: main.v_obs.clone(),
        };
        // The next action input of every running virtual row.
        let mut next = Prev::Start;
        let mut x = vec![0.0f32; r * g * d];
        let mut wts = vec![0.0f32; r * g * cap];
        for p in (i0 + 1)..=n {
            if p - 1 < ib.end {
                // Branch p - 1 starts from the greedy pick of the main logits of agent p - 1.
                let first = greedy_rows(cfg.action, &logits[p - 1], r, na);
                out.set_branch(&first, r, t_len, w, |_| branch_offset(n, p - 1));
                next = next.extended(first);
            }
            let m = (p.min(ib.end) - i0) * r;
            let branch = |v: usize| i0 + v / r;
            let qi: Vec<usize> = (0..m).map(|v| (v % r) * n + if p < n { p } else { branch(v) }).collect();
            let xm = &mut x[..m * d];
            self.embed(m, &next.input(), xm);
            if p < n {
                self.token(&mut vc, p, &qi, xm, None);
                self.f_value(&mut vc, p, &qi, xm);
                let mut lg = head::decode(&self.p.data, &self.p.layout.policy, m, xm);
                if let (Some(av), ActionKind::Discrete { .. }) = (available, cfg.action) {
                    for v in 0..m {
                        let k = (v % r) * n + p;
                        mask(&mut lg[v * na..(v + 1) * na], &av[k * na..(k + 1) * na]);
                    }
                }
                next = greedy_rows(cfg.action, &lg, m, na);
                out.set_branch(&next, r, t_len, w, |k| branch_offset(n, i0 + k) + p - (i0 + k));
            } else {
                self.token(&mut vc, n, &qi, xm, Some(&mut wts[..m * cap]));
                self.f_value(&mut vc, n, &qi, xm);
                for v in 0..m {
                    let (i, row) = (branch(v), v % r);
                    out.values[row * n + i] = dot(&wts[v * cap..(v + 1) * cap], &vc.f[v * cap..(v + 1) * cap]);
                }
            }
        }
    }
}

/// Per-branch copies of a chunk's cache `src` `[r * cap * per]`: virtual row
/// `(i - ib.start) * r + row` of the result `[r * ib.len() * cap * per]` holds positions
/// `0..=i` of `row` (the prefix branch i continues), the rest 0.
fn branch_prefixes(src: &[f32], r: usize, ib: std::ops::Range<usize>, cap: usize, per: usize) -> Vec<f32> {
    let mut dst = vec![0.0f32; r * ib.len() * cap * per];
    for (k, i) in ib.enumerate() {
        for row in 0..r {
            let (from, to, len) = (row * cap * per, (k * r + row) * cap * per, (i + 1) * per);
            dst[to..to + len].copy_from_slice(&src[from..from + len]);
        }
    }
    dst
}

/// The action input of the next token, per row.
enum TokenInput<'a> {
    Start,
    Discrete(&'a [u32]),
    Continuous(&'a [f32]),
}

/// Previous actions of a chunk's rows.
enum Prev {
    Start,
    Discrete(Vec<u32>),
    Continuous(Vec<f32>),
}

impl Prev {
    /// These rows' actions followed by `more`'s (a new branch's rows after the running ones).
    fn extended(self, more: Prev) -> Prev {
        match (self, more) {
            (Prev::Start, m) => m,
            (Prev::Discrete(mut a), Prev::Discrete(b)) => {
                a.extend(b);
                Prev::Discrete(a)
            }
            (Prev::Continuous(mut a), Prev::Continuous(b)) => {
                a.extend(b);
                Prev::Continuous(a)
            }
            _ => unreachable!("one action kind per decode"),
        }
    }

    fn input(&self) -> TokenInput<'_> {
        match self {
            Prev::Start => TokenInput::Start,
            Prev::Discrete(a) => TokenInput::Discrete(a),
            Prev::Continuous(a) => TokenInput::Continuous(a),
        }
    }
}

fn greedy_rows(kind: ActionKind, logits: &[f32], r: usize, na: usize) -> Prev {
    match kind {
        ActionKind::Discrete { .. } => {
            Prev::Discrete((0..r).map(|row| argmax(&logits[row * na..(row + 1) * na])).collect())
        }
        ActionKind::Continuous { .. } => Prev::Continuous(logits[..r * na].to_vec()),
    }
}

/// Outputs of one chunk.
struct ChunkOut {
    actions: ActionsOut,
    log_prob: Vec<f32>,
    values: Vec<f32>,
    branch: Option<ActionsOut>,
    logits: Vec<f32>,
    n: usize,
    w: usize,
}

impl ChunkOut {
    fn new(kind: ActionKind, r: usize, n: usize, req: &DecodeRequest<'_>, branches: bool) -> Self {
        let w = kind.width();
        let out_w = match kind {
            ActionKind::Discrete { n } => n,
            ActionKind::Continuous { dim } => dim,
        };
        let t = branch_len(n);
        let zeros = |k: usize| match kind {
            ActionKind::Discrete { .. } => ActionsOut::Discrete(vec![0; k]),
            ActionKind::Continuous { .. } => ActionsOut::Continuous(vec![0.0; k * w]),
        };
        ChunkOut {
            actions: zeros(r * n),
            log_prob: vec![0.0; r * n * w],
            values: if req.values { vec![0.0; r * n] } else { Vec::new() },
            branch: (req.values && branches).then(|| zeros(r * t)),
            logits: if req.keep_logits { vec![0.0; r * n * out_w] } else { Vec::new() },
            n,
            w,
        }
    }

    fn set_discrete(&mut self, row: usize, t: usize, a: u32, lp: f32) {
        if let ActionsOut::Discrete(v) = &mut self.actions {
            v[row * self.n + t] = a;
        }
        self.log_prob[row * self.n + t] = lp;
    }

    fn set_continuous(&mut self, row: usize, t: usize, a: &[f32], lp: &[f32]) {
        let k = (row * self.n + t) * self.w;
        if let ActionsOut::Continuous(v) = &mut self.actions {
            v[k..k + self.w].copy_from_slice(a);
        }
        self.log_prob[k..k + self.w].copy_from_slice(lp);
    }

    /// Stores the greedy action of each virtual row `v` of [`Inference::branches`] (row
    /// `v % r` of branch `v / r`) at branch slot `slot(branch)`.
    fn set_branch(&mut self, g: &Prev, r: usize, t_len: usize, w: usize, slot: impl Fn(usize) -> usize) {
        match (&mut self.branch, g) {
            (Some(ActionsOut::Discrete(b)), Prev::Discrete(a)) => {
                for (v, &a) in a.iter().enumerate() {
                    b[(v % r) * t_len + slot(v / r)] = a;
                }
            }
            (Some(ActionsOut::Continuous(b)), Prev::Continuous(a)) => {
                for (v, a) in a.chunks(w).enumerate() {
                    let k = ((v % r) * t_len + slot(v / r)) * w;
                    b[k..k + w].copy_from_slice(a);
                }
            }
            _ => {}
        }
    }
}

pub(crate) fn mask(logits: &mut [f32], available: &[bool]) {
    for (l, &a) in logits.iter_mut().zip(available) {
        if !a {
            *l = UNAVAILABLE_LOGIT;
        }
    }
}

/// First index of the maximum.
pub(crate) fn argmax(x: &[f32]) -> u32 {
    let mut best = 0;
    for (i, &v) in x.iter().enumerate() {
        if v > x[best] {
            best = i;
        }
    }
    best as u32
}

/// Samples (inverse CDF) or takes the argmax; returns the action and its log-prob.
pub(crate) fn pick_discrete<R: Rng>(logits: &[f32], greedy: bool, rng: &mut R) -> (u32, f32) {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let z: f32 = logits.iter().map(|l| (l - m).exp()).sum();
    let log_z = m + z.ln();
    let a = if greedy {
        argmax(logits)
    } else {
        let u: f32 = rng.random::<f32>() * z;
        let mut acc = 0.0;
        let mut pick = None;
        for (i, l) in logits.iter().enumerate() {
            let p = (l - m).exp();
            acc += p;
            // An unavailable action has p == 0 exactly and is never picked.
            if p > 0.0 && u < acc {
                pick = Some(i as u32);
                break;
            }
        }
        pick.unwrap_or_else(|| argmax(logits))
    };
    (a, logits[a as usize] - log_z)
}

pub(crate) fn gauss_logp(x: f32, mean: f32, sigma: f32) -> f32 {
    let z = (x - mean) / sigma;
    -0.5 * z * z - sigma.ln() - 0.918_938_5
}
