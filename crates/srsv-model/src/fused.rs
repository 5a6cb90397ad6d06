//! The fused training pass: forward, an [`Objective`]'s terms and a hand-written backward on
//! plain `f32` buffers, for the same network and token tree as [`SrsvNet::forward_train`].
//!
//! Burn's op-by-op autodiff spends most of a step in allocation, page faults and dispatch at
//! these sizes (d = 64); here every linear layer is one gemm over all tokens of a chunk of rows
//! and nothing is allocated per op. Rows are split into chunks of [`CHUNK_ROWS`] that run in
//! parallel; chunk gradients are summed in chunk order, so the result does not depend on the
//! thread count. The gradients go back into Burn (`FlatParams::gradients`) and Burn's Adam
//! updates the module. The training crate's tests check its loss and every gradient against
//! Burn's autodiff.
//!
//! [`SrsvNet::forward_train`]: crate::net::SrsvNet::forward_train

use rayon::prelude::*;

use crate::blocks::attention::{self, AttnTape};
use crate::blocks::fusion_mlp::{self, FusionMlpTape};
use crate::blocks::head::{self, HeadTape};
use crate::blocks::mean_agg::{self, Neighbours};
use crate::blocks::token_mlp::{self, TokenMlpTape};
use crate::config::{ActionKind, SrsvConfig, ValueMode, branch_len};
use crate::error::ModelError;
use crate::flat::{FlatParams, FuseL, Layout, MixL};
use crate::heads::UNAVAILABLE_LOGIT;
use crate::net::{HostActions, TrainBatch};
use crate::objective::{Objective, Tokens};
use crate::prim::{LnTape, add_into, gelu_bwd, gelu_fwd, lin_bwd, lin_bwd_into, lin_fwd, ln_bwd, ln_fwd};
use crate::tree::{ActionSource, KeyBlocks, TokenTree};

/// Rows per parallel chunk (a constant, so results never depend on the thread count).
pub const CHUNK_ROWS: usize = 64;
const HALF_LN_2PI: f32 = 0.918_938_5;

/// `y[row, t] = x[row, idx[t]]` over rows of `n` source tokens and `idx.len()` targets.
pub(crate) fn gather_rows(x: &[f32], r: usize, n: usize, idx: &[usize], d: usize) -> Vec<f32> {
    let mut y = Vec::with_capacity(r * idx.len() * d);
    for row in 0..r {
        for &s in idx {
            y.extend_from_slice(&x[(row * n + s) * d..(row * n + s + 1) * d]);
        }
    }
    y
}

/// Backward of [`gather_rows`]: scatter-adds `dy` into `dx` `[r * n * d]`.
pub(crate) fn scatter_rows(dx: &mut [f32], dy: &[f32], r: usize, n: usize, idx: &[usize], d: usize) {
    let l = idx.len();
    for row in 0..r {
        for (t, &s) in idx.iter().enumerate() {
            add_into(&mut dx[(row * n + s) * d..(row * n + s + 1) * d], &dy[(row * l + t) * d..(row * l + t + 1) * d]);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Composite blocks.

struct SelfAttnTape {
    q: Vec<f32>,
    k: Vec<f32>,
    v: Vec<f32>,
    att: AttnTape,
    ctx: Vec<f32>,
}

/// What a self-mixing slot keeps for its backward.
enum MixTape {
    Attn(SelfAttnTape),
    Mlp(TokenMlpTape),
    /// The mean aggregation reads only its inputs.
    Mean,
}

/// Sizes and visibility of a slot pass: `r` rows of `l` tokens.
#[derive(Clone, Copy)]
struct SlotShape<'a> {
    r: usize,
    l: usize,
    d: usize,
    h: usize,
    keys: &'a KeyBlocks,
    nb: Neighbours<'a>,
}

/// A self-mixing slot's output (before the residual) over `x` `[r * l * d]`. `qkv` are the
/// attention's projections when the caller already has them (the discrete action table).
fn mix_fwd(
    w: &[f32],
    mix: &MixL,
    sh: SlotShape<'_>,
    x: &[f32],
    qkv: Option<(Vec<f32>, Vec<f32>, Vec<f32>)>,
) -> (Vec<f32>, MixTape) {
    let m = sh.r * sh.l;
    match mix {
        MixL::Attn(a) => {
            let (q, k, v) = qkv.unwrap_or_else(|| attention::qkv_fwd(w, a, m, x));
            let (ctx, att) = attention::fused_fwd(&q, &k, &v, sh.r, sh.l, sh.l, sh.d, sh.h, sh.keys);
            let out = lin_fwd(w, &a.o, m, &ctx);
            (out, MixTape::Attn(SelfAttnTape { q, k, v, att, ctx }))
        }
        MixL::Mlp(l) => {
            let (out, t) = token_mlp::fused_fwd(w, l, m, x);
            (out, MixTape::Mlp(t))
        }
        MixL::Mean(l) => (mean_agg::fused_fwd(w, l, sh.r, sh.l, sh.l, x, x, sh.nb), MixTape::Mean),
    }
}

/// The input gradients of a self-mixing slot whose q/k/v projections were taken from a table
/// (the caller runs their backward per table row).
struct QkvGrads {
    dq: Vec<f32>,
    dk: Vec<f32>,
    dv: Vec<f32>,
}

/// Backward of [`mix_fwd`]: adds `dx` into `dx_acc`, or, with `split_qkv` (attention only),
/// returns the q/k/v gradients instead of running their projections' backward.
#[allow(clippy::too_many_arguments)]
fn mix_bwd(
    w: &[f32],
    g: &mut [f32],
    mix: &MixL,
    sh: SlotShape<'_>,
    x: &[f32],
    t: &MixTape,
    dout: &[f32],
    dx_acc: &mut [f32],
    split_qkv: bool,
) -> Option<QkvGrads> {
    let m = sh.r * sh.l;
    match (mix, t) {
        (MixL::Attn(a), MixTape::Attn(t)) => {
            let dctx = lin_bwd(w, g, &a.o, m, &t.ctx, dout, true).expect("dx");
            let (dq, dk, dv) =
                attention::fused_bwd(&t.q, &t.k, &t.v, &t.att, &dctx, None, sh.r, sh.l, sh.l, sh.d, sh.h, sh.keys);
            if split_qkv {
                return Some(QkvGrads { dq, dk, dv });
            }
            lin_bwd_into(w, g, &a.q, m, x, &dq, dx_acc);
            lin_bwd_into(w, g, &a.k, m, x, &dk, dx_acc);
            lin_bwd_into(w, g, &a.v, m, x, &dv, dx_acc);
            None
        }
        (MixL::Mlp(l), MixTape::Mlp(t)) => {
            token_mlp::fused_bwd(w, g, l, m, x, t, dout, dx_acc);
            None
        }
        (MixL::Mean(l), MixTape::Mean) => {
            let (dq, dkv) = mean_agg::fused_bwd(w, g, l, sh.r, sh.l, sh.l, x, x, sh.nb, dout);
            add_into(dx_acc, &dq);
            add_into(dx_acc, &dkv);
            None
        }
        _ => unreachable!("tape of another slot"),
    }
}

/// What a fusion slot keeps for its backward.
enum FuseTape {
    Attn { qc: Vec<f32>, kc: Vec<f32>, vc: Vec<f32>, catt: AttnTape, cctx: Vec<f32> },
    Mlp(FusionMlpTape),
    Mean,
}

struct EncTape {
    x: Vec<f32>,
    mix: MixTape,
    ln1: LnTape,
    x1: Vec<f32>,
    m1: Vec<f32>,
    g: Vec<f32>,
    ln2: LnTape,
}

/// Discrete action embedding (and, with an attention self slot, the first block's q/k/v
/// projections), one row per action index.
struct ActTable {
    idx: Vec<usize>,
    rows: usize,
    e0: Vec<f32>,
    ln: LnTape,
    x: Vec<f32>,
    qkv: Option<(Vec<f32>, Vec<f32>, Vec<f32>)>,
}

struct DecTape {
    x: Vec<f32>,
    mix: MixTape,
    ln1: LnTape,
    x1: Vec<f32>,
    fuse: FuseTape,
    ln2: LnTape,
    x2: Vec<f32>,
    m1: Vec<f32>,
    g: Vec<f32>,
    ln3: LnTape,
}

/// The value path's tape: f_theta's pre-activation, its LayerNorm, its input to the output
/// layer, the per-token f, and the (agent, token) each value reads.
type ValueTape = (Vec<f32>, LnTape, Vec<f32>, Vec<f32>, Vec<(usize, usize)>);

/// A chunk's forward pass: what its backward reads.
struct Forward {
    y0: Vec<f32>,
    ln0: LnTape,
    z1: Vec<f32>,
    ln_e: LnTape,
    enc_tapes: Vec<EncTape>,
    /// Encoder output ô `[r * n * d]`.
    rep: Vec<f32>,
    act_in: Vec<f32>,
    table: Option<ActTable>,
    act_tape: Option<(Vec<f32>, LnTape)>,
    repq: Vec<f32>,
    dec_tapes: Vec<DecTape>,
    /// Decoder output `[r * l * d]`.
    hid: Vec<f32>,
    main_h: Vec<f32>,
    /// Policy head outputs `[r * n * head width]`.
    out: Vec<f32>,
    head_t: HeadTape,
    /// Values `[r * n]`.
    values: Vec<f32>,
    mat_t: Option<HeadTape>,
    f_t: Option<ValueTape>,
}

/// The value weights: the last fusion slot's attention (head-averaged), if it has one.
fn last_attention(dec_tapes: &[DecTape]) -> Option<&Vec<f32>> {
    match dec_tapes.last().map(|t| &t.fuse) {
        Some(FuseTape::Attn { catt, .. }) => Some(&catt.p),
        _ => None,
    }
}

/// Everything fixed for a pass.
struct Plan<'a> {
    p: &'a FlatParams,
    tree: &'a TokenTree,
    main_tree: bool,
    /// The decoder's attention blocks (of `tree`) and the encoder's (complete).
    keys: KeyBlocks,
    enc_keys: KeyBlocks,
    n: usize,
    /// Weight of each computed value term: n / K with K sampled branches per row, else 1.
    value_weight: f32,
}

/// What every part of a chunk's pass reads: the arena, its layout and config, the token tree,
/// and the sizes of `r` rows of `n` agents and `l` tree tokens (`m_enc = r n` encoder and
/// `m_dec = r l` decoder tokens; `od` observation floats per agent).
struct Dims<'a> {
    w: &'a [f32],
    lay: &'a Layout,
    cfg: &'a SrsvConfig,
    tree: &'a TokenTree,
    n: usize,
    d: usize,
    h: usize,
    l: usize,
    m_enc: usize,
    m_dec: usize,
    od: usize,
}

impl<'a> Plan<'a> {
    /// The [`Dims`] of a chunk of `r` rows.
    fn dims(&self, r: usize) -> Dims<'a> {
        let (p, tree) = (self.p, self.tree);
        let cfg = &p.cfg;
        let (n, l) = (self.n, tree.len());
        Dims {
            w: &p.data,
            lay: &p.layout,
            cfg,
            tree,
            n,
            d: cfg.n_embd,
            h: cfg.n_head,
            l,
            m_enc: r * n,
            m_dec: r * l,
            od: cfg.obs_dim,
        }
    }

    /// The encoder's slot shape: every agent sees every agent.
    fn enc_shape(&self, r: usize) -> SlotShape<'_> {
        let cfg = &self.p.cfg;
        SlotShape { r, l: self.n, d: cfg.n_embd, h: cfg.n_head, keys: &self.enc_keys, nb: Neighbours::All }
    }

    /// The decoder's slot shape over the token tree: each token sees its visible tokens.
    fn dec_shape(&self, r: usize) -> SlotShape<'_> {
        let cfg = &self.p.cfg;
        SlotShape {
            r,
            l: self.tree.len(),
            d: cfg.n_embd,
            h: cfg.n_head,
            keys: &self.keys,
            nb: Neighbours::Visible { prefix: &self.tree.prefix, own: &self.tree.own },
        }
    }

    /// Forward, the objective's terms and backward for rows `r0..r0 + r` of `tb` (rows
    /// `batch_rows` of the caller's batch).
    fn chunk<O: Objective>(
        &self,
        tb: &TrainBatch<'_>,
        batch_rows: &[usize],
        r0: usize,
        r: usize,
        obj: &O,
    ) -> (Vec<f32>, O::Sums) {
        let mut g = vec![0.0f32; self.p.data.len()];
        let fw = self.forward(tb, r0, r);
        let (dout, dvalues, sums) = self.output_grads(tb, &fw, batch_rows, r0, r, obj, &mut g);
        self.backward(fw, &dout, &dvalues, r, &mut g);
        (g, sums)
    }

    /// The forward pass of rows `r0..r0 + r`: encoder, decoder over the token tree, the policy
    /// head on the main tokens and the values.
    fn forward(&self, tb: &TrainBatch<'_>, r0: usize, r: usize) -> Forward {
        let Dims { w, lay, tree, n, d, h, l, m_enc, m_dec, od, .. } = self.dims(r);
        let tb = *tb;

        // ---- Encoder.
        let obs = &tb.obs[r0 * n * od..(r0 + r) * n * od];
        let (y0, ln0) = ln_fwd(w, &lay.obs_ln, od, obs);
        let z1 = lin_fwd(w, &lay.obs_fc, m_enc, &y0);
        let g1 = gelu_fwd(&z1);
        let (mut x, ln_e) = ln_fwd(w, &lay.emb_ln, d, &g1);
        let enc_shape = self.enc_shape(r);
        let mut enc_tapes = Vec::with_capacity(lay.enc.len());
        for e in &lay.enc {
            let (mut s1, mix) = mix_fwd(w, &e.mix, enc_shape, &x, None);
            add_into(&mut s1, &x);
            let (x1, ln1) = ln_fwd(w, &e.ln1, d, &s1);
            let m1 = lin_fwd(w, &e.fc1, m_enc, &x1);
            let gg = gelu_fwd(&m1);
            let mut s2 = lin_fwd(w, &e.fc2, m_enc, &gg);
            add_into(&mut s2, &x1);
            let (x2, ln2) = ln_fwd(w, &e.ln2, d, &s2);
            enc_tapes.push(EncTape { x, mix, ln1, x1, m1, g: gg, ln2 });
            x = x2;
        }
        let rep = x;

        // ---- Decoder input: action tokens (none without a decoder: the heads read ô).
        let has_dec = !lay.dec.is_empty();
        let dec_shape = self.dec_shape(r);
        let (act_in, act_idx) = if has_dec { self.action_tokens(&tb, r0, r) } else { (Vec::new(), None) };
        // Discrete actions: a token's embedding and its first block's q, k, v depend on its
        // action index alone, so they are computed once per index (|A| + 1 rows) and gathered.
        let table = act_idx.as_ref().map(|idx| {
            let act = lay.act.as_ref().expect("decoder");
            let e0 = w[act.w.clone()].to_vec();
            let rows = act.d_in;
            let ge = gelu_fwd(&e0);
            let (x, ln) = ln_fwd(w, lay.act_ln.as_ref().expect("decoder"), d, &ge);
            let qkv = match &lay.dec[0].mix {
                MixL::Attn(a) => Some(attention::qkv_fwd(w, a, rows, &x)),
                _ => None,
            };
            ActTable { idx: idx.clone(), rows, e0, ln, x, qkv }
        });
        let (mut x, act_tape) = match (&table, has_dec) {
            (Some(t), _) => (gather_rows(&t.x, 1, t.rows, &t.idx, d), None),
            (None, true) => {
                let e0 = lin_fwd(w, lay.act.as_ref().expect("decoder"), m_dec, &act_in);
                let ge = gelu_fwd(&e0);
                let (x, ln) = ln_fwd(w, lay.act_ln.as_ref().expect("decoder"), d, &ge);
                (x, Some((e0, ln)))
            }
            (None, false) => (rep.clone(), None),
        };
        let repq = if self.main_tree { rep.clone() } else { gather_rows(&rep, r, n, &tree.query, d) };
        let gather_q = |qa: Vec<f32>| if self.main_tree { qa } else { gather_rows(&qa, r, n, &tree.query, d) };
        let mut dec_tapes = Vec::with_capacity(lay.dec.len());
        for (bi, db) in lay.dec.iter().enumerate() {
            let qkv = match (&table, bi) {
                (Some(ActTable { qkv: Some((q, k, v)), idx, rows, .. }), 0) => Some((
                    gather_rows(q, 1, *rows, idx, d),
                    gather_rows(k, 1, *rows, idx, d),
                    gather_rows(v, 1, *rows, idx, d),
                )),
                _ => None,
            };
            let (mut s1, mix) = mix_fwd(w, &db.mix, dec_shape, &x, qkv);
            add_into(&mut s1, &x);
            let (x1, ln1) = ln_fwd(w, &db.ln1, d, &s1);
            let (mut s2, fuse) = match &db.fuse {
                FuseL::Attn(ca) => {
                    let qc = gather_q(lin_fwd(w, &ca.q, m_enc, &rep));
                    let kc = lin_fwd(w, &ca.k, m_dec, &x1);
                    let vc = lin_fwd(w, &ca.v, m_dec, &x1);
                    let (cctx, catt) = attention::fused_fwd(&qc, &kc, &vc, r, l, l, d, h, dec_shape.keys);
                    let out = lin_fwd(w, &ca.o, m_dec, &cctx);
                    (out, FuseTape::Attn { qc, kc, vc, catt, cctx })
                }
                FuseL::Mlp(fl) => {
                    let qg = gather_q(lin_fwd(w, &fl.fc_q, m_enc, &rep));
                    let (out, t) = fusion_mlp::fused_fwd(w, fl, m_dec, &x1, &qg);
                    (out, FuseTape::Mlp(t))
                }
                FuseL::Mean(gl) => (mean_agg::fused_fwd(w, gl, r, l, l, &repq, &x1, dec_shape.nb), FuseTape::Mean),
            };
            add_into(&mut s2, &repq);
            let (x2, ln2) = ln_fwd(w, &db.ln2, d, &s2);
            let m1 = lin_fwd(w, &db.fc1, m_dec, &x2);
            let gg = gelu_fwd(&m1);
            let mut s3 = lin_fwd(w, &db.fc2, m_dec, &gg);
            add_into(&mut s3, &x2);
            let (x3, ln3) = ln_fwd(w, &db.ln3, d, &s3);
            // With an attention table, block 0's input is only needed per index.
            let x_in = if table.as_ref().is_some_and(|t| t.qkv.is_some()) && bi == 0 { Vec::new() } else { x };
            dec_tapes.push(DecTape { x: x_in, mix, ln1, x1, fuse, ln2, x2, m1, g: gg, ln3 });
            x = x3;
        }
        let hid = x; // [r * l * d]

        // ---- Policy head on the main tokens.
        let main_h: Vec<f32> = if self.main_tree {
            hid.clone()
        } else {
            (0..r).flat_map(|row| hid[row * l * d..(row * l + n) * d].iter().copied()).collect()
        };
        let (out, head_t) = head::fused_fwd(w, &lay.policy, m_enc, &main_h);

        let (values, mat_t, f_t) = self.values_fwd(&rep, &hid, &dec_tapes, r);
        Forward {
            y0,
            ln0,
            z1,
            ln_e,
            enc_tapes,
            rep,
            act_in,
            table,
            act_tape,
            repq,
            dec_tapes,
            hid,
            main_h,
            out,
            head_t,
            values,
            mat_t,
            f_t,
        }
    }

    /// The values of `r` rows: MAT's head on the encoder output, or f_theta on the decoder's
    /// tokens weighted by the last fusion slot's attention (or uniformly).
    fn values_fwd(
        &self,
        rep: &[f32],
        hid: &[f32],
        dec_tapes: &[DecTape],
        r: usize,
    ) -> (Vec<f32>, Option<HeadTape>, Option<ValueTape>) {
        let Dims { w, lay, cfg, tree, n, d, h, l, m_enc, m_dec, .. } = self.dims(r);
        let values: Vec<f32>;
        let mut mat_t = None;
        let mut f_t = None;
        // The value weights: the last fusion slot's attention (head-averaged), or uniform over
        // each token's visible tokens.
        let attn_p = last_attention(dec_tapes);
        match cfg.value {
            ValueMode::Mat => {
                let hl = lay.mat_value.as_ref().expect("mat head");
                let (v, t) = head::fused_fwd(w, hl, m_enc, rep);
                values = v;
                mat_t = Some(t);
            }
            mode => {
                let vl = lay.value.as_ref().expect("f_theta");
                let oa = lin_fwd(w, &vl.obs, m_enc, rep);
                let og = if self.main_tree { oa } else { gather_rows(&oa, r, n, &tree.query, d) };
                let mut z = lin_fwd(w, &vl.emb, m_dec, hid);
                add_into(&mut z, &og);
                let gz = gelu_fwd(&z);
                let (yz, lnz) = ln_fwd(w, &vl.ln, d, &gz);
                let f = lin_fwd(w, &vl.out, m_dec, &yz); // [r * l]
                // (agent, token) of each value: the token whose weights the value reads. With
                // sampled branches only the sampled agents have one (the others stay 0 with
                // weight 0 in the loss).
                let rows_of: Vec<(usize, usize)> = if mode == ValueMode::SrsvPrefix {
                    (0..n).map(|i| (i, i)).collect()
                } else {
                    tree.value_agent.iter().copied().zip(tree.appended.iter().copied()).collect()
                };
                let kb = &self.keys;
                let mut v = vec![0.0f32; m_enc];
                for row in 0..r {
                    let fr = &f[row * l..(row + 1) * l];
                    for &(i, t) in &rows_of {
                        v[row * n + i] = match attn_p {
                            Some(pc) => {
                                let blk = &kb.blocks[kb.of_token[t].0];
                                let cols = blk.cols();
                                let o = blk.off + (t - blk.q.start) * cols;
                                let mut acc = 0.0f32;
                                for hh in 0..h {
                                    let pr = &pc[(row * h + hh) * kb.size + o..][..cols];
                                    acc += pr.iter().enumerate().map(|(c, a)| a * fr[blk.key(c)]).sum::<f32>();
                                }
                                acc / h as f32
                            }
                            None => {
                                let vis = (0..tree.prefix[t]).chain(tree.own[t].clone());
                                vis.map(|j| fr[j]).sum::<f32>() / tree.visible_count(t) as f32
                            }
                        };
                    }
                }
                values = v;
                f_t = Some((z, lnz, yz, f, rows_of));
            }
        }

        (values, mat_t, f_t)
    }

    /// The objective's terms of the chunk's outputs and their gradients: w.r.t. the policy
    /// head's outputs and the values (returned), and w.r.t. the std parameters (into `g`).
    #[allow(clippy::too_many_arguments)] // the chunk's rows, its forward and the objective
    fn output_grads<O: Objective>(
        &self,
        tb: &TrainBatch<'_>,
        fw: &Forward,
        batch_rows: &[usize],
        r0: usize,
        r: usize,
        obj: &O,
        g: &mut [f32],
    ) -> (Vec<f32>, Vec<f32>, O::Sums) {
        let Dims { w, lay, cfg, tree, n, m_enc, .. } = self.dims(r);
        let (out, values) = (&fw.out, &fw.values);
        let mut sums = O::Sums::default();
        let mut dvalues = vec![0.0f32; m_enc];
        let toks = |units| Tokens { rows: batch_rows, n, units };
        let value_agents: Vec<usize> =
            if cfg.value == ValueMode::Srsv { tree.value_agent.clone() } else { (0..n).collect() };
        let mut weight = vec![0.0f32; n];
        for &i in &value_agents {
            weight[i] = self.value_weight;
        }
        obj.value(toks(1), values, &weight, &mut dvalues, &mut sums);
        let mut dout = vec![0.0f32; out.len()];
        let mut dstd = vec![0.0f32; cfg.action.width()];
        let mut dent = vec![0.0f32; m_enc];
        match cfg.action {
            ActionKind::Discrete { n: na } => {
                let HostActions::Discrete(acts) = tb.actions else { unreachable!("checked") };
                let acts = &acts[r0 * n..(r0 + r) * n];
                let avail = tb.available.map(|a| &a[r0 * n * na..(r0 + r) * n * na]);
                // Log-softmax over the available actions, its probabilities and entropy.
                let (mut lp_all, mut pr) = (vec![0.0f32; m_enc * na], vec![0.0f32; m_enc * na]);
                let (mut lp, mut ent) = (vec![0.0f32; m_enc], vec![0.0f32; m_enc]);
                for k in 0..m_enc {
                    let mut zm: Vec<f32> = out[k * na..(k + 1) * na].to_vec();
                    if let Some(av) = avail {
                        for j in 0..na {
                            if !av[k * na + j] {
                                zm[j] = UNAVAILABLE_LOGIT;
                            }
                        }
                    }
                    let mx = zm.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    let lse = mx + zm.iter().map(|v| (v - mx).exp()).sum::<f32>().ln();
                    let la = &mut lp_all[k * na..(k + 1) * na];
                    la.iter_mut().zip(&zm).for_each(|(l, v)| *l = v - lse);
                    let pk = &mut pr[k * na..(k + 1) * na];
                    pk.iter_mut().zip(&*la).for_each(|(p, l)| *p = l.exp());
                    ent[k] = -pk.iter().zip(&*la).map(|(p, l)| p * l).sum::<f32>();
                    lp[k] = la[acts[k] as usize];
                }
                let mut dlp = vec![0.0f32; m_enc];
                obj.policy(toks(1), &lp, &ent, &mut dlp, &mut dent, &mut sums);
                for k in 0..m_enc {
                    let a = acts[k] as usize;
                    for j in 0..na {
                        if avail.is_some_and(|av| !av[k * na + j]) {
                            continue;
                        }
                        let (p, l) = (pr[k * na + j], lp_all[k * na + j]);
                        let onehot = if j == a { 1.0 } else { 0.0 };
                        dout[k * na + j] = dlp[k] * (onehot - p) + dent[k] * (-p * (l + ent[k]));
                    }
                }
            }
            ActionKind::Continuous { dim } => {
                let HostActions::Continuous(acts) = tb.actions else { unreachable!("checked") };
                let acts = &acts[r0 * n * dim..(r0 + r) * n * dim];
                let sp = &w[lay.std.clone().expect("std")];
                let sig: Vec<f32> = sp.iter().map(|&p| 0.5 / (1.0 + (-p).exp())).collect();
                // A Gaussian per dimension: each dimension is a log-probability unit.
                let (mut zz, mut lp, mut ent) =
                    (vec![0.0f32; m_enc * dim], vec![0.0f32; m_enc * dim], vec![0.0f32; m_enc * dim]);
                for i in 0..m_enc * dim {
                    let j = i % dim;
                    zz[i] = (acts[i] - out[i]) / sig[j];
                    lp[i] = -0.5 * zz[i] * zz[i] - sig[j].ln() - HALF_LN_2PI;
                    ent[i] = sig[j].ln() + 0.5 + HALF_LN_2PI;
                }
                let mut dlp = vec![0.0f32; m_enc * dim];
                obj.policy(toks(dim), &lp, &ent, &mut dlp, &mut dent, &mut sums);
                for i in 0..m_enc * dim {
                    let (k, j) = (i / dim, i % dim);
                    dout[i] = dlp[i] * zz[i] / sig[j];
                    dstd[j] += dlp[i] * (zz[i] * zz[i] - 1.0) / sig[j] + dent[k] / sig[j];
                }
            }
        }
        if let Some(sr) = &lay.std {
            let sp = &w[sr.clone()];
            for (j, &pj) in sp.iter().enumerate() {
                let s = 1.0 / (1.0 + (-pj).exp());
                g[sr.start + j] += dstd[j] * 0.5 * s * (1.0 - s);
            }
        }

        (dout, dvalues, sums)
    }

    /// The value path's backward: into `g`, `d_rep` (the encoder output) and `dhid` (the
    /// decoder's tokens); returns the gradient of the last fusion slot's attention weights.
    fn values_bwd(
        &self,
        fw: &Forward,
        dvalues: &[f32],
        r: usize,
        g: &mut [f32],
        d_rep: &mut [f32],
        dhid: &mut [f32],
    ) -> Option<Vec<f32>> {
        let Dims { w, lay, cfg, tree, n, d, h, l, m_enc, m_dec, .. } = self.dims(r);
        let (rep, hid) = (&fw.rep, &fw.hid);
        let attn_p = last_attention(&fw.dec_tapes);
        let mut dw_last: Option<Vec<f32>> = None;
        match cfg.value {
            ValueMode::Mat => {
                let hl = lay.mat_value.as_ref().expect("mat head");
                let dr = head::fused_bwd(w, g, hl, m_enc, rep, fw.mat_t.as_ref().expect("tape"), dvalues);
                add_into(d_rep, &dr);
            }
            _ => {
                let vl = lay.value.as_ref().expect("f_theta");
                let (z, lnz, yz, f, rows_of) = fw.f_t.as_ref().expect("tape");
                // V_i = mean_h sum_j P[h, t_i, j] f_j (or sum over the visible j of f_j / count).
                let mut df = vec![0.0f32; m_dec];
                let kb = &self.keys;
                let mut dw = vec![0.0f32; if attn_p.is_some() { r * kb.size } else { 0 }];
                for row in 0..r {
                    for &(i, t) in rows_of {
                        let dvi = dvalues[row * n + i];
                        if dvi == 0.0 {
                            continue;
                        }
                        match attn_p {
                            Some(pc) => {
                                let blk = &kb.blocks[kb.of_token[t].0];
                                let cols = blk.cols();
                                let o = blk.off + (t - blk.q.start) * cols;
                                for c in 0..cols {
                                    let j = blk.key(c);
                                    dw[row * kb.size + o + c] += dvi * f[row * l + j];
                                    let mut pm = 0.0f32;
                                    for hh in 0..h {
                                        pm += pc[(row * h + hh) * kb.size + o + c];
                                    }
                                    df[row * l + j] += dvi * pm / h as f32;
                                }
                            }
                            None => {
                                let share = dvi / tree.visible_count(t) as f32;
                                for j in (0..tree.prefix[t]).chain(tree.own[t].clone()) {
                                    df[row * l + j] += share;
                                }
                            }
                        }
                    }
                }
                dw_last = attn_p.is_some().then_some(dw);
                let dyz = lin_bwd(w, g, &vl.out, m_dec, yz, &df, true).expect("dx");
                let dgz = ln_bwd(w, g, &vl.ln, d, lnz, &dyz);
                let dz = gelu_bwd(z, &dgz);
                lin_bwd_into(w, g, &vl.emb, m_dec, hid, &dz, dhid);
                let doa = if self.main_tree {
                    dz
                } else {
                    let mut acc = vec![0.0f32; m_enc * d];
                    scatter_rows(&mut acc, &dz, r, n, &tree.query, d);
                    acc
                };
                lin_bwd_into(w, g, &vl.obs, m_enc, rep, &doa, d_rep);
            }
        }
        dw_last
    }

    /// The backward pass of the chunk, from the gradients of its outputs, into `g`.
    fn backward(&self, fw: Forward, dout: &[f32], dvalues: &[f32], r: usize, g: &mut [f32]) {
        let Dims { w, lay, tree, n, d, h, l, m_enc, m_dec, od, .. } = self.dims(r);
        let (enc_shape, dec_shape) = (self.enc_shape(r), self.dec_shape(r));
        let has_dec = !lay.dec.is_empty();
        let mut d_rep = vec![0.0f32; m_enc * d];
        let dmain = head::fused_bwd(w, g, &lay.policy, m_enc, &fw.main_h, &fw.head_t, dout);
        let mut dhid = vec![0.0f32; m_dec * d];
        if self.main_tree {
            add_into(&mut dhid, &dmain);
        } else {
            for row in 0..r {
                add_into(&mut dhid[row * l * d..(row * l + n) * d], &dmain[row * n * d..(row + 1) * n * d]);
            }
        }
        let dw_last = self.values_bwd(&fw, dvalues, r, g, &mut d_rep, &mut dhid);
        let Forward { y0, ln0, z1, ln_e, enc_tapes, rep, act_in, table, act_tape, repq, dec_tapes, .. } = fw;
        let scatter_q = |dq: Vec<f32>| {
            if self.main_tree {
                dq
            } else {
                let mut acc = vec![0.0f32; m_enc * d];
                scatter_rows(&mut acc, &dq, r, n, &tree.query, d);
                acc
            }
        };

        // Decoder blocks, last first.
        let mut dx = dhid;
        let mut drepq = vec![0.0f32; m_dec * d];
        let last = lay.dec.len().saturating_sub(1);
        for (bi, (db, t)) in lay.dec.iter().zip(&dec_tapes).enumerate().rev() {
            let ds3 = ln_bwd(w, g, &db.ln3, d, &t.ln3, &dx);
            let mut dx2 = ds3.clone();
            let dgg = lin_bwd(w, g, &db.fc2, m_dec, &t.g, &ds3, true).expect("dx");
            let dm1 = gelu_bwd(&t.m1, &dgg);
            lin_bwd_into(w, g, &db.fc1, m_dec, &t.x2, &dm1, &mut dx2);
            let ds2 = ln_bwd(w, g, &db.ln2, d, &t.ln2, &dx2);
            add_into(&mut drepq, &ds2);
            let dx1 = match (&db.fuse, &t.fuse) {
                (FuseL::Attn(ca), FuseTape::Attn { qc, kc, vc, catt, cctx }) => {
                    let dcctx = lin_bwd(w, g, &ca.o, m_dec, cctx, &ds2, true).expect("dx");
                    let extra = if bi == last { dw_last.as_deref() } else { None };
                    let (dqc, dkc, dvc) =
                        attention::fused_bwd(qc, kc, vc, catt, &dcctx, extra, r, l, l, d, h, dec_shape.keys);
                    lin_bwd_into(w, g, &ca.q, m_enc, &rep, &scatter_q(dqc), &mut d_rep);
                    let mut dx1 = lin_bwd(w, g, &ca.k, m_dec, &t.x1, &dkc, true).expect("dx");
                    lin_bwd_into(w, g, &ca.v, m_dec, &t.x1, &dvc, &mut dx1);
                    dx1
                }
                (FuseL::Mlp(fl), FuseTape::Mlp(ft)) => {
                    let mut dx1 = vec![0.0f32; m_dec * d];
                    let dqg = fusion_mlp::fused_bwd(w, g, fl, m_dec, &t.x1, ft, &ds2, &mut dx1);
                    lin_bwd_into(w, g, &fl.fc_q, m_enc, &rep, &scatter_q(dqg), &mut d_rep);
                    dx1
                }
                (FuseL::Mean(gl), FuseTape::Mean) => {
                    let (dq, dkv) = mean_agg::fused_bwd(w, g, gl, r, l, l, &repq, &t.x1, dec_shape.nb, &ds2);
                    add_into(&mut drepq, &dq);
                    dkv
                }
                _ => unreachable!("tape of another slot"),
            };
            let ds1 = ln_bwd(w, g, &db.ln1, d, &t.ln1, &dx1);
            let mut dxin = ds1.clone();
            match (&table, bi) {
                (Some(tab), 0) => {
                    // Sum the per-token gradients per action index, then back through the table.
                    let rows = tab.rows;
                    let sum = |dt: &[f32]| {
                        let mut acc = vec![0.0f32; rows * d];
                        scatter_rows(&mut acc, dt, 1, rows, &tab.idx, d);
                        acc
                    };
                    match mix_bwd(w, g, &db.mix, dec_shape, &t.x, &t.mix, &ds1, &mut dxin, tab.qkv.is_some()) {
                        Some(QkvGrads { dq, dk, dv }) => {
                            let MixL::Attn(sa) = &db.mix else { unreachable!("q/k/v only from attention") };
                            let (dqt, dkt, dvt) = (sum(&dq), sum(&dk), sum(&dv));
                            let mut dxt = sum(&dxin);
                            lin_bwd_into(w, g, &sa.q, rows, &tab.x, &dqt, &mut dxt);
                            lin_bwd_into(w, g, &sa.k, rows, &tab.x, &dkt, &mut dxt);
                            lin_bwd_into(w, g, &sa.v, rows, &tab.x, &dvt, &mut dxt);
                            dx = dxt; // per index from here on
                        }
                        None => dx = sum(&dxin),
                    }
                }
                _ => {
                    mix_bwd(w, g, &db.mix, dec_shape, &t.x, &t.mix, &ds1, &mut dxin, false);
                    dx = dxin;
                }
            }
        }
        if has_dec {
            if self.main_tree {
                add_into(&mut d_rep, &drepq);
            } else {
                scatter_rows(&mut d_rep, &drepq, r, n, &tree.query, d);
            }
        }
        // Action embedding (or, without a decoder, the heads' gradient on ô).
        match (&table, act_tape) {
            (Some(tab), _) => {
                let dge = ln_bwd(w, g, lay.act_ln.as_ref().expect("decoder"), d, &tab.ln, &dx);
                let de0 = gelu_bwd(&tab.e0, &dge);
                add_into(&mut g[lay.act.as_ref().expect("decoder").w.clone()], &de0);
            }
            (None, Some((e0, ln_a))) => {
                let dge = ln_bwd(w, g, lay.act_ln.as_ref().expect("decoder"), d, &ln_a, &dx);
                let de0 = gelu_bwd(&e0, &dge);
                lin_bwd(w, g, lay.act.as_ref().expect("decoder"), m_dec, &act_in, &de0, false);
            }
            (None, None) => add_into(&mut d_rep, &dx),
        }
        // Encoder blocks, last first.
        let mut dxe = d_rep;
        for (e, t) in lay.enc.iter().zip(&enc_tapes).rev() {
            let ds2 = ln_bwd(w, g, &e.ln2, d, &t.ln2, &dxe);
            let mut dx1 = ds2.clone();
            let dgg = lin_bwd(w, g, &e.fc2, m_enc, &t.g, &ds2, true).expect("dx");
            let dm1 = gelu_bwd(&t.m1, &dgg);
            lin_bwd_into(w, g, &e.fc1, m_enc, &t.x1, &dm1, &mut dx1);
            let ds1 = ln_bwd(w, g, &e.ln1, d, &t.ln1, &dx1);
            let mut dxin = ds1.clone();
            mix_bwd(w, g, &e.mix, enc_shape, &t.x, &t.mix, &ds1, &mut dxin, false);
            dxe = dxin;
        }
        let dg1 = ln_bwd(w, g, &lay.emb_ln, d, &ln_e, &dxe);
        let dz1 = gelu_bwd(&z1, &dg1);
        let dy0 = lin_bwd(w, g, &lay.obs_fc, m_enc, &y0, &dz1, true).expect("dx");
        ln_bwd(w, g, &lay.obs_ln, od, &ln0, &dy0);
    }

    /// Action inputs of every token: discrete one-hot indices (0 = start) or continuous vectors.
    fn action_tokens(&self, b: &TrainBatch<'_>, r0: usize, r: usize) -> (Vec<f32>, Option<Vec<usize>>) {
        let (n, tree) = (self.n, self.tree);
        let l = tree.len();
        let t_len = branch_len(n);
        match (b.actions, self.p.cfg.action) {
            (HostActions::Discrete(taken), ActionKind::Discrete { .. }) => {
                let branch = match b.branch {
                    Some(HostActions::Discrete(x)) => x,
                    _ => &[],
                };
                let mut idx = Vec::with_capacity(r * l);
                for row in r0..r0 + r {
                    for src in &tree.action {
                        idx.push(match *src {
                            ActionSource::Start => 0,
                            ActionSource::Taken(j) => taken[row * n + j] as usize + 1,
                            ActionSource::Branch(q) => branch[row * t_len + q] as usize + 1,
                        });
                    }
                }
                (Vec::new(), Some(idx))
            }
            (HostActions::Continuous(taken), ActionKind::Continuous { dim }) => {
                let branch = match b.branch {
                    Some(HostActions::Continuous(x)) => x,
                    _ => &[],
                };
                let mut x = vec![0.0f32; r * l * dim];
                for (ri, row) in (r0..r0 + r).enumerate() {
                    for (k, src) in tree.action.iter().enumerate() {
                        let from = match *src {
                            ActionSource::Start => continue,
                            ActionSource::Taken(j) => &taken[(row * n + j) * dim..(row * n + j + 1) * dim],
                            ActionSource::Branch(q) => &branch[(row * t_len + q) * dim..(row * t_len + q + 1) * dim],
                        };
                        x[(ri * l + k) * dim..(ri * l + k + 1) * dim].copy_from_slice(from);
                    }
                }
                (x, None)
            }
            _ => unreachable!("checked by the caller"),
        }
    }
}

/// The checked branch draw of a batch: (K, per-row agents as `usize`), or `None` for all.
fn sampled_branches(
    tb: &TrainBatch<'_>,
    branches: Option<&[u32]>,
    cfg: &crate::config::SrsvConfig,
) -> Result<Option<(usize, Vec<usize>)>, ModelError> {
    let Some(sets) = branches else { return Ok(None) };
    let (rows, n) = (tb.rows, tb.n);
    if !cfg.needs_branches() {
        return Err(ModelError::Input("sampled branches need the greedy SrSv value".into()));
    }
    if sets.is_empty() || sets.len() % rows != 0 || sets.len() / rows > n {
        return Err(ModelError::Input(format!("{} sampled branches do not fill {rows} rows of 1..={n}", sets.len())));
    }
    let k = sets.len() / rows;
    for row in sets.chunks(k) {
        if row.iter().any(|&i| i as usize >= n) || row.windows(2).any(|w| w[0] >= w[1]) {
            return Err(ModelError::Input(format!("sampled branches {row:?} are not ascending agents of 0..{n}")));
        }
    }
    Ok((k < n).then(|| (k, sets.iter().map(|&i| i as usize).collect())))
}

/// A batch with its rows reordered (owned copies of every per-row input).
struct PermutedBatch {
    obs: Vec<f32>,
    taken_d: Vec<u32>,
    taken_c: Vec<f32>,
    available: Option<Vec<bool>>,
    branch_d: Vec<u32>,
    branch_c: Vec<f32>,
}

/// `x` holds `order.len()` rows of `per` values: the rows in `order`.
fn take_rows<T: Copy>(x: &[T], order: &[usize], per: usize) -> Vec<T> {
    order.iter().flat_map(|&r| x[r * per..(r + 1) * per].iter().copied()).collect()
}

impl PermutedBatch {
    fn new(tb: &TrainBatch<'_>, order: &[usize], cfg: &crate::config::SrsvConfig, n: usize) -> Self {
        let (wd, bl) = (cfg.action.width(), branch_len(n));
        let host = |x: Option<HostActions<'_>>, per: usize| match x {
            Some(HostActions::Discrete(a)) => (take_rows(a, order, per), Vec::new()),
            Some(HostActions::Continuous(a)) => (Vec::new(), take_rows(a, order, per * wd)),
            None => (Vec::new(), Vec::new()),
        };
        let (taken_d, taken_c) = host(Some(tb.actions), n);
        let (branch_d, branch_c) = host(tb.branch, bl);
        PermutedBatch {
            obs: take_rows(tb.obs, order, n * cfg.obs_dim),
            taken_d,
            taken_c,
            available: tb.available.map(|a| take_rows(a, order, a.len() / tb.rows)),
            branch_d,
            branch_c,
        }
    }

    /// The batch `tb` reads in this order.
    fn view<'s>(&'s self, tb: &TrainBatch<'_>) -> TrainBatch<'s> {
        let acts = |d: &'s [u32], c: &'s [f32], like: HostActions<'_>| match like {
            HostActions::Discrete(_) => HostActions::Discrete(d),
            HostActions::Continuous(_) => HostActions::Continuous(c),
        };
        TrainBatch {
            rows: tb.rows,
            n: tb.n,
            obs: &self.obs,
            actions: acts(&self.taken_d, &self.taken_c, tb.actions),
            available: self.available.as_deref(),
            branch: tb.branch.map(|x| acts(&self.branch_d, &self.branch_c, x)),
        }
    }
}

/// Consecutive rows (after sorting) that share a branch draw (`None`: every branch), and how
/// many there are.
type RowGroup = (Option<Vec<usize>>, usize);

/// The gradient of `obj` over a minibatch (the arena layout of the [`FlatParams`]) and its
/// sums, training the values of the greedy branches `branches` (`[rows * K]` agents per row,
/// ascending, K < n) or of every branch (`None`). Each sampled value term is weighted n / K.
pub fn loss_and_grad<O: Objective>(
    p: &FlatParams,
    tb: &TrainBatch<'_>,
    branches: Option<&[u32]>,
    obj: &O,
) -> Result<(Vec<f32>, O::Sums), ModelError> {
    let cfg = &p.cfg;
    let (rows, n) = (tb.rows, tb.n);
    if rows == 0 || n == 0 || tb.obs.len() != rows * n * cfg.obs_dim {
        return Err(ModelError::Input(format!(
            "batch of {rows} rows x {n} agents with {} obs floats does not fit obs_dim {}",
            tb.obs.len(),
            cfg.obs_dim
        )));
    }
    let w = cfg.action.width();
    let tree = TokenTree::for_config(cfg, n);
    match (tb.actions, cfg.action) {
        (HostActions::Discrete(a), ActionKind::Discrete { n: na }) if a.len() == rows * n => {
            if let Some(x) = a.iter().find(|&&x| x as usize >= na) {
                return Err(ModelError::Input(format!("action {x} out of range 0..{na}")));
            }
        }
        (HostActions::Continuous(a), ActionKind::Continuous { dim }) if a.len() == rows * n * dim => {}
        _ => return Err(ModelError::Input("actions do not match the model's action space".into())),
    }
    if cfg.needs_branches() {
        let want = rows * branch_len(n) * w;
        let ok = match tb.branch {
            Some(HostActions::Discrete(x)) => x.len() == want,
            Some(HostActions::Continuous(x)) => x.len() == want,
            None => false,
        };
        if !ok {
            return Err(ModelError::Input("greedy successors need the branch actions of every row".into()));
        }
    }
    let sampled = sampled_branches(tb, branches, cfg)?;
    // Rows that drew the same branches share a tree: sort them together (a stable order, so
    // the chunks and the gradient sum are the same at any thread count).
    let (order, groups): (Vec<usize>, Vec<RowGroup>) = match &sampled {
        None => ((0..rows).collect(), vec![(None, rows)]),
        Some((k, sets)) => {
            let set = |row: usize| &sets[row * k..(row + 1) * k];
            let mut order: Vec<usize> = (0..rows).collect();
            order.sort_by(|&x, &y| set(x).cmp(set(y)));
            let mut groups: Vec<RowGroup> = Vec::new();
            for (pos, &row) in order.iter().enumerate() {
                match groups.last_mut() {
                    Some((Some(g), len)) if pos > 0 && set(order[pos - 1]) == set(row) => {
                        debug_assert_eq!(g.len(), *k);
                        *len += 1;
                    }
                    _ => groups.push((Some(set(row).to_vec()), 1)),
                }
            }
            (order, groups)
        }
    };
    let permuted = sampled.as_ref().map(|_| PermutedBatch::new(tb, &order, cfg, n));
    let tb = match &permuted {
        Some(pb) => pb.view(tb),
        None => *tb,
    };
    let value_weight = match &sampled {
        Some((k, _)) => n as f32 / *k as f32,
        None => 1.0,
    };
    let trees: Vec<TokenTree> = groups
        .iter()
        .map(|(set, _)| match set {
            Some(s) => TokenTree::with_branches(cfg, n, Some(s)),
            None => tree.clone(),
        })
        .collect();
    let plans: Vec<Plan<'_>> = trees
        .iter()
        .map(|t| Plan {
            p,
            main_tree: t.len() == n,
            keys: KeyBlocks::of_tree(t),
            enc_keys: KeyBlocks::full(n, n),
            tree: t,
            n,
            value_weight,
        })
        .collect();
    let mut chunks: Vec<(usize, usize, usize)> = Vec::new();
    let mut g0 = 0;
    for (gi, &(_, len)) in groups.iter().enumerate() {
        for r0 in (g0..g0 + len).step_by(CHUNK_ROWS) {
            chunks.push((gi, r0, CHUNK_ROWS.min(g0 + len - r0)));
        }
        g0 += len;
    }
    let parts: Vec<(Vec<f32>, O::Sums)> =
        chunks.par_iter().map(|&(gi, r0, r)| plans[gi].chunk(&tb, &order[r0..r0 + r], r0, r, obj)).collect();
    let mut grads = vec![0.0f32; p.data.len()];
    let mut sums = O::Sums::default();
    for (g, cs) in parts {
        add_into(&mut grads, &g);
        O::merge(&mut sums, cs);
    }
    Ok((grads, sums))
}
