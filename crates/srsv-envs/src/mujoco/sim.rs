//! The MuJoCo-backed HalfCheetah env (compiled with the `mujoco` feature).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use mujoco_rs::prelude::*;
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use serde_json::json;

use super::HalfCheetahConfig;
use super::partition::Partition;
use crate::env::{ActionSpace, Actions, ActionsMut, EnvSpec, EpisodeMetrics, MultiAgentEnv, StepOutcome};
use crate::error::EnvError;
use crate::rng::EnvRng;

/// Compiled models by file: env copies share one (MuJoCo compiles the XML, and warns, once).
fn load_model(path: &Path) -> Result<Arc<MjModel>, EnvError> {
    static CACHE: OnceLock<Mutex<HashMap<PathBuf, Arc<MjModel>>>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    let mut map = cache.lock().expect("model cache lock");
    if let Some(m) = map.get(path) {
        return Ok(m.clone());
    }
    let model =
        MjModel::from_xml(path).map_err(|e| EnvError::config("model_file", path.display(), format!("{e:?}")))?;
    let model = Arc::new(model);
    map.insert(path.to_path_buf(), model.clone());
    Ok(model)
}

/// Episode counters a snapshot keeps.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Progress {
    t: usize,
    reward_sum: f64,
    x_start: f64,
}

/// Multi-agent HalfCheetah.
pub struct HalfCheetah {
    cfg: HalfCheetahConfig,
    spec: EnvSpec,
    part: Partition,
    model: Arc<MjModel>,
    data: MjData<Arc<MjModel>>,
    dt: f64,
    obs: Vec<f32>,
    active: Vec<bool>,
    rewards: Vec<f32>,
    terms: [f32; 2],
    last_ctrl: Vec<f64>,
    progress: Progress,
}

impl HalfCheetah {
    /// Loads the model and builds the env (call `reset` before stepping).
    pub fn new(cfg: HalfCheetahConfig) -> Result<Self, EnvError> {
        cfg.validate()?;
        let path = cfg.model_path()?;
        if !path.is_file() {
            return Err(EnvError::config("model_file", path.display(), "no such file (run scripts/setup-mujoco.sh)"));
        }
        let model = load_model(&path)?;
        let (nq, nv, nu) = (model.ffi().nq, model.ffi().nv, model.ffi().nu);
        if (nq, nv, nu) != (9, 9, 6) {
            return Err(EnvError::config(
                "model_file",
                path.display(),
                format!("not HalfCheetah: nq = {nq}, nv = {nv}, nu = {nu} (want 9, 9, 6)"),
            ));
        }
        let dt = model.ffi().opt.timestep * cfg.frame_skip as f64;
        let data = MjData::new(model.clone());
        let part = cfg.partition()?;
        let n = part.n_agents();
        let spec = EnvSpec {
            name: "mujoco-halfcheetah".into(),
            n_agents: n,
            obs_dim: part.obs_dim(),
            state_dim: 17,
            agent_state_dim: 17,
            action: ActionSpace::Continuous { dim: 6 / n },
            max_steps: cfg.max_steps,
            primary_metric: "avg_step_reward".into(),
            selection_metric: "avg_step_reward".into(),
        };
        Ok(HalfCheetah {
            obs: vec![0.0; n * spec.obs_dim],
            active: vec![true; n],
            rewards: vec![0.0; n],
            terms: [0.0; 2],
            last_ctrl: vec![0.0; 6],
            progress: Progress::default(),
            cfg,
            spec,
            part,
            model,
            data,
            dt,
        })
    }

    /// qpos (9) and qvel (9) of the current state.
    pub fn qpos_qvel(&self) -> (Vec<f64>, Vec<f64>) {
        (self.data.qpos().to_vec(), self.data.qvel().to_vec())
    }

    fn observe(&mut self) {
        let (qp, qv) = (self.data.qpos().to_vec(), self.data.qvel().to_vec());
        self.part.observe(&qp, &qv, &mut self.obs);
    }
}

impl MultiAgentEnv for HalfCheetah {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut EnvRng) -> Result<(), EnvError> {
        self.data.reset();
        let noise = f64::from(self.cfg.reset_noise);
        let qpos0: Vec<f64> = self.model.qpos0().to_vec();
        for (q, q0) in self.data.qpos_mut().iter_mut().zip(&qpos0) {
            *q = q0 + if noise > 0.0 { rng.random_range(-noise..noise) } else { 0.0 };
        }
        for v in self.data.qvel_mut().iter_mut() {
            let z: f64 = StandardNormal.sample(rng);
            *v = noise * z;
        }
        self.data.forward();
        self.progress = Progress { t: 0, reward_sum: 0.0, x_start: self.data.qpos()[0] };
        self.last_ctrl.fill(0.0);
        self.observe();
        Ok(())
    }

    fn step(&mut self, actions: Actions<'_>, _rng: &mut EnvRng) -> Result<StepOutcome, EnvError> {
        let Actions::Continuous(a) = actions else {
            return Err(EnvError::BadAction("mujoco-halfcheetah takes continuous actions".into()));
        };
        if a.len() != 6 {
            return Err(EnvError::BadAction(format!("need 6 action values (all agents), got {}", a.len())));
        }
        if let Some(k) = a.iter().position(|x| !x.is_finite()) {
            return Err(EnvError::BadAction(format!("action value {k} is not finite ({})", a[k])));
        }
        if self.progress.t >= self.cfg.max_steps {
            return Err(EnvError::BadAction("the episode is over: reset first".into()));
        }
        let per = self.spec.action.width();
        let mut ctrl = [0.0f64; 6];
        for (agent, acts) in self.part.actuators.iter().enumerate() {
            for (j, &act) in acts.iter().enumerate() {
                ctrl[act] = f64::from(a[agent * per + j]).clamp(-1.0, 1.0);
            }
        }
        self.data.ctrl_mut().copy_from_slice(&ctrl);
        let x0 = self.data.qpos()[0];
        for _ in 0..self.cfg.frame_skip {
            self.data.step();
        }
        let x1 = self.data.qpos()[0];
        let forward = f64::from(self.cfg.forward_weight) * (x1 - x0) / self.dt;
        let cost = f64::from(self.cfg.ctrl_cost) * ctrl.iter().map(|c| c * c).sum::<f64>();
        let reward = (forward - cost) as f32;
        self.terms = [forward as f32, -cost as f32];
        self.rewards.fill(reward);
        self.last_ctrl.copy_from_slice(&ctrl);
        self.progress.t += 1;
        self.progress.reward_sum += f64::from(reward);
        self.observe();
        let truncated = self.progress.t >= self.cfg.max_steps;
        Ok(StepOutcome { reward, terminated: false, truncated })
    }

    fn obs(&self) -> &[f32] {
        &self.obs
    }

    fn state(&self) -> Vec<f32> {
        // gym's 17-dim observation: qpos without the root x, then qvel.
        let q = self.data.qpos();
        let v = self.data.qvel();
        q[1..].iter().chain(v.iter()).map(|&x| x as f32).collect()
    }

    fn active_agents(&self) -> &[bool] {
        &self.active
    }

    fn agent_rewards(&self) -> &[f32] {
        &self.rewards
    }

    fn reward_terms(&self) -> Vec<(&'static str, f32)> {
        vec![("forward", self.terms[0]), ("ctrl", self.terms[1])]
    }

    fn metrics(&self) -> EpisodeMetrics {
        let t = self.progress.t.max(1) as f64;
        EpisodeMetrics(vec![
            ("avg_step_reward".into(), self.progress.reward_sum / t),
            ("distance".into(), self.data.qpos()[0] - self.progress.x_start),
        ])
    }

    fn reference_actions(&self, out: ActionsMut<'_>) -> Result<(), EnvError> {
        match out {
            ActionsMut::Continuous(o) => {
                o.fill(0.0);
                Ok(())
            }
            ActionsMut::Discrete(_) => Err(EnvError::BadAction("mujoco-halfcheetah takes continuous actions".into())),
        }
    }

    fn record_header(&self) -> serde_json::Value {
        json!({"env": "mujoco-halfcheetah", "partition": self.cfg.partition, "n_agents": self.spec.n_agents, "dt": self.dt})
    }

    fn record_frame(&self) -> serde_json::Value {
        json!({"t": self.progress.t, "qpos": self.data.qpos(), "qvel": self.data.qvel(), "ctrl": self.last_ctrl})
    }

    fn snapshot(&self) -> serde_json::Value {
        json!({
            "qpos": self.data.qpos(),
            "qvel": self.data.qvel(),
            "qacc_warmstart": self.data.qacc_warmstart(),
            "last_ctrl": self.last_ctrl,
            "progress": self.progress,
        })
    }

    fn restore(&mut self, s: &serde_json::Value) -> Result<(), EnvError> {
        let bad = |e: serde_json::Error| EnvError::BadSnapshot(e.to_string());
        let qpos: Vec<f64> = serde_json::from_value(s["qpos"].clone()).map_err(bad)?;
        let qvel: Vec<f64> = serde_json::from_value(s["qvel"].clone()).map_err(bad)?;
        let warm: Vec<f64> = serde_json::from_value(s["qacc_warmstart"].clone()).map_err(bad)?;
        let ctrl: Vec<f64> = serde_json::from_value(s["last_ctrl"].clone()).map_err(bad)?;
        let progress: Progress = serde_json::from_value(s["progress"].clone()).map_err(bad)?;
        if qpos.len() != 9 || qvel.len() != 9 || warm.len() != 9 || ctrl.len() != 6 {
            return Err(EnvError::BadSnapshot("HalfCheetah snapshots hold 9 qpos, 9 qvel, 6 controls".into()));
        }
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(&qpos);
        self.data.qvel_mut().copy_from_slice(&qvel);
        self.data.qacc_warmstart_mut().copy_from_slice(&warm);
        self.data.forward();
        self.last_ctrl = ctrl;
        self.progress = progress;
        self.observe();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream_rng;

    fn env(partition: &str, k: usize) -> HalfCheetah {
        HalfCheetah::new(HalfCheetahConfig {
            partition: partition.into(),
            agent_obsk: k,
            ..HalfCheetahConfig::default()
        })
        .expect("run scripts/setup-mujoco.sh and source target/mujoco/env.sh")
    }

    #[test]
    fn the_model_loads_with_its_sizes() {
        let e = env("6x1", 0);
        assert_eq!((e.model.ffi().nq, e.model.ffi().nv, e.model.ffi().nu), (9, 9, 6));
        assert!((e.dt - 0.05).abs() < 1e-12);
    }

    #[test]
    fn obs_sizes_per_partition_and_k() {
        for (p, k, agents, obs) in [("2x3", 0, 2, 11), ("2x3", 1, 2, 12), ("6x1", 0, 6, 7), ("6x1", 1, 6, 9)] {
            let mut e = env(p, k);
            e.reset(&mut stream_rng(0, "env", 0)).unwrap();
            assert_eq!((e.spec().n_agents, e.spec().obs_dim), (agents, obs), "{p} k={k}");
            assert_eq!(e.obs().len(), agents * obs);
            assert_eq!(e.state().len(), 17);
        }
    }

    fn rollout(seed: u64, steps: usize) -> (Vec<f32>, Vec<f64>) {
        let mut e = env("2x3", 1);
        let mut rng = stream_rng(seed, "env", 0);
        e.reset(&mut rng).unwrap();
        let mut rewards = vec![];
        for t in 0..steps {
            let a: Vec<f32> = (0..6).map(|k| ((t * 6 + k) as f32 * 0.37).sin()).collect();
            rewards.push(e.step(Actions::Continuous(&a), &mut rng).unwrap().reward);
        }
        (rewards, e.qpos_qvel().0)
    }

    #[test]
    fn the_same_actions_give_the_same_state() {
        assert_eq!(rollout(4, 50), rollout(4, 50));
        assert_ne!(rollout(4, 50).1, rollout(5, 50).1);
    }

    #[test]
    fn zero_actions_give_about_zero_forward_reward() {
        let mut e = env("6x1", 0);
        let mut rng = stream_rng(1, "env", 0);
        e.reset(&mut rng).unwrap();
        let mut total = 0.0;
        for _ in 0..200 {
            total += e.step(Actions::Continuous(&[0.0; 6]), &mut rng).unwrap().reward;
        }
        assert!((total / 200.0).abs() < 0.05, "mean step reward {}", total / 200.0);
    }

    #[test]
    fn snapshot_continues_identically() {
        let mut a = env("6x1", 1);
        let mut rng = stream_rng(2, "env", 0);
        a.reset(&mut rng).unwrap();
        let act: Vec<f32> = (0..6).map(|k| k as f32 * 0.3 - 0.8).collect();
        for _ in 0..10 {
            a.step(Actions::Continuous(&act), &mut rng).unwrap();
        }
        let mut b = env("6x1", 1);
        b.restore(&a.snapshot()).unwrap();
        for _ in 0..20 {
            let ra = a.step(Actions::Continuous(&act), &mut rng).unwrap();
            let rb = b.step(Actions::Continuous(&act), &mut rng).unwrap();
            assert_eq!(ra, rb);
        }
    }
}
