//! What a fused training pass differentiates.
//!
//! The fused passes ([`crate::fused::loss_and_grad`], [`crate::mappo::fused::loss_and_grad`])
//! compute, for each chunk of rows, every token's policy log-probabilities and entropies and its
//! value prediction, hand them to an [`Objective`], and back-propagate the gradients it returns.
//! What the loss is (PPO's clipped surrogate, its value clip and Huber, the entropy bonus) is the
//! training crate's: this crate knows the networks and their distributions, not the algorithm.

/// The tokens of one chunk, in the order the pass computes them: `n` tokens for each row of
/// `rows` (indices into the caller's batch: the pass may reorder rows to share work), and
/// `units` log-probabilities per token (a token's, or one per action dimension).
#[derive(Clone, Copy, Debug)]
pub struct Tokens<'a> {
    /// Batch rows of the chunk, in computation order.
    pub rows: &'a [usize],
    /// Tokens per row.
    pub n: usize,
    /// Log-probabilities (and entropies) per token.
    pub units: usize,
}

impl Tokens<'_> {
    /// `(chunk token, batch token)` of every token of the chunk, in order: the chunk's `k`-th
    /// token is row `rows[k / n]`'s token `k % n`, at `rows[k / n] * n + k % n` in the batch.
    pub fn pairs(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let n = self.n;
        self.rows.iter().enumerate().flat_map(move |(pos, &row)| (0..n).map(move |a| (pos * n + a, row * n + a)))
    }
}

/// A differentiable function of the policy's log-probabilities and entropies and of the value
/// predictions, summed over tokens: the pass calls it once per chunk (chunks of a fixed size,
/// merged in order, so the result never depends on the thread count).
pub trait Objective: Sync {
    /// Running sums of one chunk (the loss terms and diagnostics the caller reports).
    type Sums: Default + Send;

    /// Folds a chunk's sums into the total (called in chunk order).
    fn merge(total: &mut Self::Sums, part: Self::Sums);

    /// The policy terms of `t`'s tokens: `lp`, `ent` hold `[tokens * units]` log-probabilities
    /// and entropies; writes `d loss / d lp` per unit into `dlp` and `d loss / d entropy` (the
    /// same for every unit of a token) per token into `dent`.
    fn policy(&self, t: Tokens<'_>, lp: &[f32], ent: &[f32], dlp: &mut [f32], dent: &mut [f32], sums: &mut Self::Sums);

    /// The value terms of `t`'s tokens (`t.units` is 1): `values` `[tokens]`, each token's term
    /// weighted by `weight[token % n]` (0: not trained in this pass); writes `d loss / d value`
    /// into `dvalues` (left at 0 where the weight is 0).
    fn value(&self, t: Tokens<'_>, values: &[f32], weight: &[f32], dvalues: &mut [f32], sums: &mut Self::Sums);
}
