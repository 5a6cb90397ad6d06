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

use crate::config::{SrsvConfig, Successors, ValueMode, branch_len};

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
    /// Token index of each agent's appended value token (SrSv modes), in agent order.
    pub appended: Vec<usize>,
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
        Self::from_visibility(n, action, (0..n).collect(), (1..=n).collect(), vec![0..0; n], Vec::new())
    }

    /// A tree from each token's visible main prefix and own range (builds `hidden`).
    pub fn from_visibility(
        n: usize,
        action: Vec<ActionSource>,
        query: Vec<usize>,
        prefix: Vec<usize>,
        own: Vec<std::ops::Range<usize>>,
        appended: Vec<usize>,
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
        TokenTree { n, action, query, hidden, appended, prefix, own }
    }

    /// Number of tokens token `t` sees.
    pub fn visible_count(&self, t: usize) -> usize {
        self.prefix[t] + self.own[t].len()
    }

    /// The tree a config needs at `n` agents.
    pub fn for_config(cfg: &SrsvConfig, n: usize) -> Self {
        let mut action: Vec<ActionSource> =
            (0..n).map(|j| if j == 0 { ActionSource::Start } else { ActionSource::Taken(j - 1) }).collect();
        let mut query: Vec<usize> = (0..n).collect();
        // visible[t] = list of tokens t sees, as (main prefix length, extra token range).
        let mut main_prefix: Vec<usize> = (0..n).map(|j| j + 1).collect();
        let mut own: Vec<std::ops::Range<usize>> = vec![0..0; n];
        let mut appended = Vec::new();
        match (cfg.value, cfg.successors) {
            (ValueMode::Srsv, Successors::Greedy) => {
                let mut k = 0;
                for i in 0..n {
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
                }
                debug_assert_eq!(k, branch_len(n));
            }
            (ValueMode::Srsv, Successors::Taken) => {
                for i in 0..n {
                    action.push(ActionSource::Taken(n - 1));
                    query.push(i);
                    main_prefix.push(n);
                    let t = action.len();
                    own.push(t - 1..t);
                    appended.push(t - 1);
                }
            }
            _ => {}
        }
        Self::from_visibility(n, action, query, main_prefix, own, appended)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ActionKind;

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
}
