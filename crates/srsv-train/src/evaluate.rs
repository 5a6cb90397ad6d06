//! Evaluation: episodes x seeds at one or more populations, mean ± std of every metric.
//!
//! Seed `s` runs `episodes` env copies in parallel, copy `k` on stream `k` of `("eval", s)`,
//! one episode each. Populations reuse the same seeds, so a population sweep compares like with
//! like. Actions come from an [`Actor`]: a reference policy (nominal, random) or a trained model.

use std::path::PathBuf;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;
use srsv_envs::record::EpisodeRecorder;
use srsv_envs::{ActionBuf, ActionSpace, EnvConfig, EnvRng, EnvSpec, EpisodeMetrics, VecEnv, stream_rng};

use crate::error::{Error, Result};
use crate::stats::Summary;

/// Picks the joint actions of every copy from the batch's current observations.
pub trait Actor {
    /// Fills `out` for the current state of `envs` (rows of finished copies are ignored).
    fn act(&mut self, envs: &VecEnv, out: &mut ActionBuf) -> Result<()>;
}

/// Scripted reference policies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReferencePolicy {
    /// The env's scripted controller: DubinsCar's nominal controller (zero residual, u = u_ref),
    /// SMAC's heuristic (attack the closest enemy until it dies, medivacs heal the closest
    /// damaged ally). Called `nominal` or `heuristic`.
    Nominal,
    /// Random actions: uniform over available actions (discrete), standard normal raw
    /// actions (continuous; DubinsCar then applies u_ref + 2 tanh(noise)).
    Random,
}

impl std::str::FromStr for ReferencePolicy {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "nominal" | "heuristic" => Ok(ReferencePolicy::Nominal),
            "random" => Ok(ReferencePolicy::Random),
            other => Err(Error::input(format!("unknown policy `{other}` (known: nominal, heuristic, random)"))),
        }
    }
}

/// An [`Actor`] for a [`ReferencePolicy`].
pub struct ReferenceActor {
    policy: ReferencePolicy,
    rng: EnvRng,
}

impl ReferenceActor {
    /// The actor; `seed` drives the random policy.
    pub fn new(policy: ReferencePolicy, seed: u64) -> Self {
        ReferenceActor { policy, rng: stream_rng(seed, "eval-policy", 0) }
    }
}

impl Actor for ReferenceActor {
    fn act(&mut self, envs: &VecEnv, out: &mut ActionBuf) -> Result<()> {
        match (self.policy, out) {
            (ReferencePolicy::Nominal, out) => envs.reference_actions(out)?,
            (ReferencePolicy::Random, ActionBuf::Continuous(a)) => {
                a.iter_mut().for_each(|x| *x = StandardNormal.sample(&mut self.rng));
            }
            (ReferencePolicy::Random, ActionBuf::Discrete(a)) => {
                let masks = envs.masks().ok_or_else(|| Error::Internal("discrete env without masks".into()))?;
                let ActionSpace::Discrete { n } = envs.spec().action else { unreachable!() };
                for (agent, slot) in a.iter_mut().enumerate() {
                    let m = &masks[agent * n..(agent + 1) * n];
                    let k = m.iter().filter(|&&b| b).count();
                    let pick = if k == 0 { 0 } else { self.rng.random_range(0..k) };
                    *slot = m.iter().enumerate().filter(|&(_, &b)| b).nth(pick).map_or(0, |(i, _)| i as u32);
                }
            }
        }
        Ok(())
    }
}

/// A trained policy acting in the eval envs (sampling from its own eval streams, or greedy).
pub struct PolicyActor {
    policy: std::sync::Arc<dyn crate::policy::RolloutPolicy>,
    rngs: Vec<EnvRng>,
    memory: Option<crate::policy::Memory>,
    seed: u64,
    greedy: bool,
}

impl PolicyActor {
    /// An actor for envs of `spec`; refuses a model built for another observation or action.
    pub fn new(
        policy: std::sync::Arc<dyn crate::policy::RolloutPolicy>,
        spec: &EnvSpec,
        seed: u64,
        greedy: bool,
    ) -> Result<Self> {
        policy.check_env(spec)?;
        Ok(PolicyActor { policy, rngs: Vec::new(), memory: None, seed, greedy })
    }
}

impl Actor for PolicyActor {
    fn act(&mut self, envs: &VecEnv, out: &mut ActionBuf) -> Result<()> {
        use srsv_model::infer::ActionsOut;
        let copies = envs.copies();
        let n = envs.spec().n_agents;
        if self.rngs.len() != copies {
            self.rngs = (0..copies).map(|k| stream_rng(self.seed, "eval-policy", k as u64)).collect();
        }
        // Each copy plays one episode from a zero recurrent state (no auto-reset here).
        if let Some(w) = self.policy.memory_width()
            && self.memory.as_ref().is_none_or(|m| m.actor.len() != copies * n * w)
        {
            self.memory = Some(crate::policy::Memory::zeros(copies * n, w));
        }
        let x = crate::policy::PolicyInput {
            rows: copies,
            n,
            obs: envs.obs(),
            available: envs.masks(),
            states: None,
            greedy: self.greedy,
            values: false,
        };
        let dec = self.policy.decode(&x, &mut self.rngs, self.memory.as_mut())?;
        match (dec.actions, out) {
            (ActionsOut::Discrete(a), ActionBuf::Discrete(o)) => o.copy_from_slice(&a),
            (ActionsOut::Continuous(a), ActionBuf::Continuous(o)) => o.copy_from_slice(&a),
            _ => return Err(Error::Internal("action kind mismatch".into())),
        }
        Ok(())
    }
}

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct EvalRequest {
    /// The env (its population is replaced by each entry of `populations`).
    pub env: EnvConfig,
    /// Populations to evaluate.
    pub populations: Vec<usize>,
    /// Episodes per seed.
    pub episodes: usize,
    /// First seed.
    pub seed: u64,
    /// Number of consecutive seeds.
    pub seeds: usize,
    /// Record episode 0 of the first seed (single population only).
    pub record: Option<PathBuf>,
    /// Show a progress bar on a terminal.
    pub progress: bool,
}

/// Results of one population.
#[derive(Clone, Debug, Serialize)]
pub struct PopulationResult {
    /// Number of agents.
    pub agents: usize,
    /// Episodes evaluated (episodes x seeds).
    pub episodes: usize,
    /// Every metric's summary over all episodes, in the env's order.
    pub metrics: Vec<(String, Summary)>,
    /// Wall time of this population's evaluation (s).
    pub wall_s: f64,
}

impl PopulationResult {
    /// Summary of a metric by name.
    pub fn get(&self, name: &str) -> Option<Summary> {
        self.metrics.iter().find(|(k, _)| k == name).map(|(_, s)| *s)
    }
}

/// Runs the evaluation. `make_actor(spec, seed)` builds the actor for one (population, seed).
pub fn evaluate(
    req: &EvalRequest,
    mut make_actor: impl FnMut(&EnvSpec, u64) -> Result<Box<dyn Actor>>,
) -> Result<Vec<PopulationResult>> {
    if req.populations.is_empty() {
        return Err(Error::input("no population to evaluate"));
    }
    if let Some(&bad) = req.populations.iter().find(|&&n| n == 0) {
        return Err(Error::input(format!("--agents: population {bad} is not allowed (need at least one agent)")));
    }
    if req.record.is_some() && req.populations.len() > 1 {
        return Err(Error::input("--record needs a single --agents value"));
    }
    if req.episodes == 0 || req.seeds == 0 {
        return Err(Error::input("need at least one episode and one seed"));
    }
    if req.seed.checked_add(req.seeds as u64).is_none() {
        return Err(Error::input(format!("--seed {}: seed + seeds overflows a 64-bit seed", req.seed)));
    }
    let total_steps = req.populations.len() * req.seeds;
    let bar = if req.progress { ProgressBar::new(total_steps as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} seeds {elapsed_precise} ETA {eta}")
            .expect("valid template"),
    );
    let mut results = Vec::new();
    for (pi, &n) in req.populations.iter().enumerate() {
        bar.set_prefix(format!("eval n={n}"));
        let t0 = Instant::now();
        let cfg = req.env.with_agents(n)?;
        cfg.validate()?;
        let mut episodes: Vec<EpisodeMetrics> = Vec::new();
        for si in 0..req.seeds {
            let seed = req.seed + si as u64;
            let mut envs = VecEnv::new(req.episodes, seed, "eval", false, |_| cfg.build())?;
            envs.reset()?;
            let mut actor = make_actor(envs.spec(), seed)?;
            let mut actions = ActionBuf::for_spec(envs.spec(), envs.copies());
            let mut recorder = match (&req.record, pi, si) {
                (Some(path), 0, 0) => {
                    let mut r = EpisodeRecorder::create(path).map_err(|e| Error::io(path, e))?;
                    r.header(&envs.env(0).record_header()).map_err(|e| Error::io(path, e))?;
                    r.frame(&envs.env(0).record_frame()).map_err(|e| Error::io(path, e))?;
                    Some((r, path.clone()))
                }
                _ => None,
            };
            let mut first_metrics = None;
            while !envs.all_done() {
                actor.act(&envs, &mut actions)?;
                let recording_live = recorder.is_some() && envs.is_active(0);
                let steps = envs.step(actions.as_batch())?;
                for (k, s) in steps.iter().enumerate() {
                    if let Some(m) = &s.episode {
                        if k == 0 {
                            first_metrics = Some(m.clone());
                        }
                        episodes.push(m.clone());
                    }
                }
                if recording_live && let Some((r, path)) = recorder.as_mut() {
                    r.frame(&envs.env(0).record_frame()).map_err(|e| Error::io(path.clone(), e))?;
                }
            }
            if let Some((r, path)) = recorder {
                r.finish(&first_metrics.unwrap_or_default()).map_err(|e| Error::io(path, e))?;
            }
            bar.inc(1);
        }
        results.push(summarise(n, &episodes, t0.elapsed().as_secs_f64()));
    }
    bar.finish_and_clear();
    Ok(results)
}

fn summarise(agents: usize, episodes: &[EpisodeMetrics], wall_s: f64) -> PopulationResult {
    let names: Vec<String> = episodes.first().map(|m| m.names().map(String::from).collect()).unwrap_or_default();
    let metrics = names
        .into_iter()
        .map(|name| {
            let xs: Vec<f64> = episodes.iter().filter_map(|m| m.get(&name)).collect();
            let s = Summary::of(&xs);
            (name, s)
        })
        .collect();
    PopulationResult { agents, episodes: episodes.len(), metrics, wall_s }
}

#[cfg(test)]
mod tests {
    use super::*;
    use srsv_envs::dubins::DubinsConfig;

    fn req(populations: Vec<usize>, episodes: usize, seeds: usize) -> EvalRequest {
        let env = EnvConfig::Dubins(DubinsConfig { max_steps: 64, ..DubinsConfig::default() });
        EvalRequest { env, populations, episodes, seed: 3, seeds, record: None, progress: false }
    }

    fn nominal(_: &EnvSpec, seed: u64) -> Result<Box<dyn Actor>> {
        Ok(Box::new(ReferenceActor::new(ReferencePolicy::Nominal, seed)))
    }

    #[test]
    fn counts_every_episode_of_every_seed_and_is_reproducible() {
        let a = evaluate(&req(vec![8, 16], 3, 2), nominal).unwrap();
        assert_eq!(a.len(), 2);
        assert_eq!(a[0].episodes, 6);
        let names: Vec<&str> = a[0].metrics.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(names, ["return", "length", "reach_ratio", "safe_ratio", "success_ratio"]);
        let b = evaluate(&req(vec![8, 16], 3, 2), nominal).unwrap();
        assert_eq!(a[1].get("reach_ratio"), b[1].get("reach_ratio"));
    }

    #[test]
    fn bad_requests_are_refused() {
        assert!(evaluate(&req(vec![8, 0], 1, 1), nominal).unwrap_err().to_string().contains("population 0"));
        let mut r = req(vec![8, 16], 1, 1);
        r.record = Some(PathBuf::from("x.jsonl"));
        assert!(evaluate(&r, nominal).is_err());
    }
}
