//! The token tree of one teacher-forced decoder pass.
//!
//! The main sequence holds one token per agent (token j reads a^{j-1}, with a^0 the start
//! symbol, and its cross-attention query is ô^j). The SrSv value modes add tokens:
//!
//! - `srsv` + `greedy`: for each agent i, branch i continues the main prefix 1..i with the greedy
//!   actions of agents i..n: tokens at positions i+1..n (query ô^p) and the appended token n+1
//!   (query ô^i). A branch token sees the main tokens 1..i and the earlier tokens of its own
//!   branch, which is exactly what an incremental decode of S_i would see, so positions 1..i are
//!   computed once, in the main sequence, and shared by every branch.
//! - `srsv` + `taken`: n appended tokens, each reading a^n with query ô^i and seeing the main
//!   tokens 1..n and itself (not the other appended tokens).
//!
//! Every token sees a prefix of its own sequence, so the whole tree is one decoder pass with
//! one boolean mask. Token order: main tokens, then branch 1, branch 2, ... (the layout of the
//! stored branch actions).

use crate::config::{SrsvConfig, Successors, ValueMode, branch_offset};

/// Where a token's action input comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActionSource {
    /// The start symbol a^0.
    Start,
    /// The taken action of agent `j` (0-based).
    Taken(usize),
    /// Stored greedy branch action number `k` (index into the branch-action layout).
    Branch(usize),
}

/// The static structure of a decoder pass over `n` agents.
#[derive(Clone, Debug, PartialEq)]
pub struct TokenTree {
    /// Agents.
    pub n: usize,
    /// Each token's action input.
    pub action: Vec<ActionSource>,
    /// Each token's cross-attention query agent (0-based).
    pub query: Vec<usize>,
    /// `[L * L]`, `hidden[t * L + s]`: token `t` must not see token `s`.
    pub hidden: Vec<bool>,
    /// Token index of each appended value token (SrSv modes), in agent order.
    pub appended: Vec<usize>,
    /// The agent whose value each appended token gives (`0..n` unless branches were sampled).
    pub value_agent: Vec<usize>,
    /// `[L]`: token `t` sees tokens `0..prefix[t]` (the shared main prefix) ...
    pub prefix: Vec<usize>,
    /// `[L]`: ... and the tokens `own[t]` of its own branch (empty for main tokens). The same
    /// visibility as `hidden`, in the form the O(L) mean aggregation reads.
    pub own: Vec<std::ops::Range<usize>>,
}

impl TokenTree {
    /// Number of tokens.
    pub fn len(&self) -> usize {
        self.action.len()
    }

    /// Whether the tree is empty (never, for n >= 1).
    pub fn is_empty(&self) -> bool {
        self.action.is_empty()
    }

    /// The main sequence alone: n causal tokens (the MAT and `srsv-prefix` tree).
    pub fn main(n: usize) -> Self {
        let action = (0..n).map(|j| if j == 0 { ActionSource::Start } else { ActionSource::Taken(j - 1) }).collect();
        Self::from_visibility(n, action, (0..n).collect(), (1..=n).collect(), vec![0..0; n], Vec::new(), Vec::new())
    }

    /// A tree from each token's visible main prefix and own range (builds `hidden`).
    pub fn from_visibility(
        n: usize,
        action: Vec<ActionSource>,
        query: Vec<usize>,
        prefix: Vec<usize>,
        own: Vec<std::ops::Range<usize>>,
        appended: Vec<usize>,
        value_agent: Vec<usize>,
    ) -> Self {
        let l = action.len();
        let mut hidden = vec![true; l * l];
        for t in 0..l {
            for s in 0..prefix[t] {
                hidden[t * l + s] = false;
            }
            for s in own[t].clone() {
                hidden[t * l + s] = false;
            }
        }
        TokenTree { n, action, query, hidden, appended, value_agent, prefix, own }
    }

    /// Number of tokens token `t` sees.
    pub fn visible_count(&self, t: usize) -> usize {
        self.prefix[t] + self.own[t].len()
    }

    /// The tree a config needs at `n` agents.
    pub fn for_config(cfg: &SrsvConfig, n: usize) -> Self {
        Self::with_branches(cfg, n, None)
    }

    /// The tree of a config with only the greedy branches `sampled` (agent indices, ascending)
    /// where the value reads greedy branches; `None` = every branch. Branch tokens keep their
    /// indices into the full branch-action layout, so the stored rollout actions serve any
    /// subset.
    pub fn with_branches(cfg: &SrsvConfig, n: usize, sampled: Option<&[usize]>) -> Self {
        let mut action: Vec<ActionSource> =
            (0..n).map(|j| if j == 0 { ActionSource::Start } else { ActionSource::Taken(j - 1) }).collect();
        let mut query: Vec<usize> = (0..n).collect();
        // visible[t] = list of tokens t sees, as (main prefix length, extra token range).
        let mut main_prefix: Vec<usize> = (0..n).map(|j| j + 1).collect();
        let mut own: Vec<std::ops::Range<usize>> = vec![0..0; n];
        let mut appended = Vec::new();
        let mut value_agent = Vec::new();
        match (cfg.value, cfg.successors) {
            (ValueMode::Srsv, Successors::Greedy) => {
                for i in 0..n {
                    if sampled.is_some_and(|s| !s.contains(&i)) {
                        continue;
                    }
                    let mut k = branch_offset(n, i);
                    let start = action.len();
                    // Positions i+1..n (0-based p = i+1..n-1) then the appended token.
                    for p in (i + 1)..=n {
                        action.push(ActionSource::Branch(k));
                        k += 1;
                        query.push(if p < n { p } else { i });
                        main_prefix.push(i + 1);
                        own.push(start..action.len());
                    }
                    appended.push(action.len() - 1);
                    value_agent.push(i);
                    debug_assert_eq!(k, branch_offset(n, i) + n - i);
                }
            }
            (ValueMode::Srsv, Successors::Taken) => {
                for i in 0..n {
                    action.push(ActionSource::Taken(n - 1));
                    query.push(i);
                    main_prefix.push(n);
                    let t = action.len();
                    own.push(t - 1..t);
                    appended.push(t - 1);
                    value_agent.push(i);
                }
            }
            _ => {}
        }
        Self::from_visibility(n, action, query, main_prefix, own, appended, value_agent)
    }
}

/// A run of consecutive query tokens `q` that read the same key columns: the row's keys
/// `0..a_len`, then the keys `b` (token indices).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KeyBlock {
    /// Query tokens.
    pub q: std::ops::Range<usize>,
    /// Keys `0..a_len` (the shared main prefix) are the first columns ...
    pub a_len: usize,
    /// ... then these keys (the block's own branch).
    pub b: std::ops::Range<usize>,
    /// Offset of the block's `[q.len(), cols]` weights in one row-and-head weight buffer.
    pub off: usize,
}

impl KeyBlock {
    /// Key columns.
    pub fn cols(&self) -> usize {
        self.a_len + self.b.len()
    }

    /// The key token of column `c`.
    pub fn key(&self, c: usize) -> usize {
        if c < self.a_len { c } else { self.b.start + c - self.a_len }
    }
}

/// Which keys each query token of an attention reads, as dense blocks that hold every visible
/// key and few hidden ones: the attention then costs the visible pairs (O(n^3) per row for the
/// greedy tree) instead of all L x L (O(n^4)). Every query token sees a prefix of its block's
/// `a` columns and a prefix of its `b` columns (so the tree's `prefix` and `own`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KeyBlocks {
    /// The blocks, in query-token order.
    pub blocks: Vec<KeyBlock>,
    /// Floats of one row-and-head weight buffer (the sum of the blocks' sizes).
    pub size: usize,
    /// Per query token: (block, visible `a` columns, visible `b` columns).
    pub of_token: Vec<(usize, usize, usize)>,
}

impl KeyBlocks {
    /// Every one of `lq` queries sees all `lk` keys (the encoder).
    pub fn full(lq: usize, lk: usize) -> Self {
        KeyBlocks {
            blocks: vec![KeyBlock { q: 0..lq, a_len: lk, b: lk..lk, off: 0 }],
            size: lq * lk,
            of_token: vec![(0, lk, 0); lq],
        }
    }

    /// The visibility of a token tree (self- and cross-attention over its tokens). A new block
    /// starts where a token's own range starts elsewhere than its predecessor's.
    pub fn of_tree(tree: &TokenTree) -> Self {
        let mut blocks: Vec<KeyBlock> = Vec::new();
        let mut of_token = Vec::with_capacity(tree.len());
        for t in 0..tree.len() {
            let own = &tree.own[t];
            let same = t > 0 && own.start == tree.own[t - 1].start && own.is_empty() == tree.own[t - 1].is_empty();
            if !same {
                blocks.push(KeyBlock { q: t..t, a_len: 0, b: own.start..own.start, off: 0 });
            }
            let bi = blocks.len() - 1;
            let blk = &mut blocks[bi];
            blk.q.end = t + 1;
            blk.a_len = blk.a_len.max(tree.prefix[t]);
            blk.b.end = blk.b.end.max(own.end);
            of_token.push((bi, tree.prefix[t], own.len()));
        }
        let mut size = 0;
        for blk in &mut blocks {
            debug_assert!(blk.b.is_empty() || blk.b.start >= blk.a_len, "own keys lie after the prefix");
            blk.off = size;
            size += blk.q.len() * blk.cols();
        }
        KeyBlocks { blocks, size, of_token }
    }

    /// Whether query `t` sees column `c` of its block.
    pub fn visible(&self, t: usize, c: usize) -> bool {
        let (bi, va, vb) = self.of_token[t];
        let a_len = self.blocks[bi].a_len;
        if c < a_len { c < va } else { c - a_len < vb }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ActionKind, branch_len};

    fn cfg(v: ValueMode, s: Successors) -> SrsvConfig {
        SrsvConfig::new(4, ActionKind::Discrete { n: 3 }).with_value(v).with_successors(s)
    }

    #[test]
    fn main_tokens_are_causal() {
        let t = TokenTree::for_config(&cfg(ValueMode::Mat, Successors::Greedy), 4);
        assert_eq!(t.len(), 4);
        for a in 0..4 {
            for b in 0..4 {
                assert_eq!(t.hidden[a * 4 + b], b > a);
            }
        }
        assert_eq!(t.action[0], ActionSource::Start);
        assert_eq!(t.action[3], ActionSource::Taken(2));
    }

    #[test]
    fn greedy_branches_see_the_shared_prefix_and_their_own_tokens() {
        let n = 3;
        let t = TokenTree::for_config(&cfg(ValueMode::Srsv, Successors::Greedy), n);
        assert_eq!(t.len(), n + branch_len(n));
        // Branch 0 (agent 1): tokens 3, 4, 5 at positions 1, 2 and the appended token.
        assert_eq!(t.query[3..6], [1, 2, 0]);
        assert_eq!(t.appended, vec![5, 7, 8]);
        let l = t.len();
        let sees = |a: usize| (0..l).filter(|&b| !t.hidden[a * l + b]).collect::<Vec<_>>();
        assert_eq!(sees(4), vec![0, 3, 4]);
        assert_eq!(sees(7), vec![0, 1, 6, 7], "branch 1's appended token: main 1..2 and its branch");
        assert_eq!(sees(8), vec![0, 1, 2, 8], "branch 2 has only its appended token");
        assert_eq!(t.query[8], 2);
        assert_eq!(t.action[8], ActionSource::Branch(5));
    }

    #[test]
    fn taken_appended_tokens_see_the_whole_sequence_and_themselves() {
        let t = TokenTree::for_config(&cfg(ValueMode::Srsv, Successors::Taken), 3);
        let l = t.len();
        assert_eq!(l, 6);
        let sees = |a: usize| (0..l).filter(|&b| !t.hidden[a * l + b]).collect::<Vec<_>>();
        assert_eq!(sees(4), vec![0, 1, 2, 4]);
        assert_eq!(t.action[4], ActionSource::Taken(2));
        assert_eq!(t.query[3..], [0, 1, 2]);
    }

    #[test]
    fn key_blocks_hold_exactly_the_visible_keys() {
        for (v, s) in [
            (ValueMode::Mat, Successors::Greedy),
            (ValueMode::Srsv, Successors::Taken),
            (ValueMode::Srsv, Successors::Greedy),
        ] {
            for sampled in [None, Some(&[1usize, 3][..])] {
                let t = TokenTree::with_branches(&cfg(v, s), 4, sampled);
                let kb = KeyBlocks::of_tree(&t);
                let l = t.len();
                let mut seen = vec![false; l * l];
                for blk in &kb.blocks {
                    for q in blk.q.clone() {
                        for c in 0..blk.cols() {
                            if kb.visible(q, c) {
                                assert!(!seen[q * l + blk.key(c)], "key counted twice");
                                seen[q * l + blk.key(c)] = true;
                            }
                        }
                    }
                }
                let visible: Vec<bool> = t.hidden.iter().map(|h| !h).collect();
                assert_eq!(seen, visible, "{v:?}/{s:?} sampled {sampled:?}");
            }
        }
        // Greedy at n = 4: the main block (4 x 4) and one block per branch of n - i tokens
        // reading the i + 1 prefix keys and its own: 16 + 4*5 + 3*5 + 2*5 + 1*5 instead of 14^2.
        let kb = KeyBlocks::of_tree(&TokenTree::for_config(&cfg(ValueMode::Srsv, Successors::Greedy), 4));
        assert_eq!(kb.blocks.len(), 5);
        assert_eq!(kb.size, 16 + 20 + 15 + 10 + 5);
    }

    #[test]
    fn a_sampled_tree_keeps_the_chosen_branches_with_their_stored_actions() {
        let c = cfg(ValueMode::Srsv, Successors::Greedy);
        let full = TokenTree::for_config(&c, 4);
        let t = TokenTree::with_branches(&c, 4, Some(&[1, 3]));
        assert_eq!(t.value_agent, vec![1, 3]);
        assert_eq!(t.len(), 4 + 3 + 1);
        // Branch 1 of the full tree starts after branch 0's 4 tokens, at token 8.
        assert_eq!(t.action[4..7], full.action[8..11]);
        assert_eq!(t.query[4..7], full.query[8..11]);
        assert_eq!(t.prefix[4..7], full.prefix[8..11]);
        assert_eq!(t.action[7], full.action[13]);
        assert_eq!(t.appended, vec![6, 7]);
        assert_eq!(full.value_agent, vec![0, 1, 2, 3]);
    }
}
