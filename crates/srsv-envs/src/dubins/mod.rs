//! DubinsCar multi-agent navigation (GCBF+ geometry and dynamics, an RL reward).
//!
//! N cars drive to their own goals among oriented-rectangle obstacles. Each car observes 82
//! relative floats (self, goal, 8 nearest cars, 32 world-frame LiDAR rays); the policy outputs a
//! residual on the GCBF+ nominal controller. Cars that reach their goal stop there for good.
//! Collisions do not end the episode; the episode ends when every car has stopped (terminal) or
//! at `max_steps` (truncated).

pub mod config;
pub mod dynamics;
pub mod metrics;
pub mod nominal;
pub mod reward;
pub mod scenario;
pub mod sensing;

use serde::{Deserialize, Serialize};
use serde_json::json;

pub use config::{ActionMode, DubinsConfig, PresetScalar, PresetValue, RewardConfig, ScenarioPreset};
use dynamics::{Car, clip_control, euler_step};
use metrics::NavMetrics;
use reward::{CarStep, RewardTerms, TERM_NAMES, car_reward};
use scenario::{Obstacle, sample_scenario};
use sensing::{ObstacleIndex, Scene, Sensors, sense_all};

use crate::env::{ActionSpace, Actions, ActionsMut, EnvSpec, EpisodeMetrics, MultiAgentEnv, StepOutcome};
use crate::error::EnvError;
use crate::grid::{Aabb2, UniformGrid};
use crate::rng::EnvRng;

/// The dynamic state of an episode (what a snapshot holds).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct EpisodeState {
    area: f32,
    obstacles: Vec<Obstacle>,
    goals: Vec<[f32; 2]>,
    cars: Vec<Car>,
    /// Stopped at the goal for good.
    frozen: Vec<bool>,
    /// In collision at the current step.
    collided_now: Vec<bool>,
    /// Control applied in the last step (0 before the first).
    u_applied: Vec<[f32; 2]>,
    metrics: NavMetrics,
    t: usize,
    /// The speeds the current observation was sensed with: a car frozen by the last step had
    /// its speed zeroed after sensing, so a restore senses with these to rebuild the exact
    /// observation (empty in snapshots written before it existed).
    #[serde(default)]
    sensed_v: Vec<f32>,
}

/// The DubinsCar env.
pub struct DubinsCar {
    cfg: DubinsConfig,
    spec: EnvSpec,
    sensors: Sensors,
    st: EpisodeState,
    /// Clipped nominal control at the current state.
    u_ref: Vec<[f32; 2]>,
    obs: Vec<f32>,
    agent_rewards: Vec<f32>,
    terms: [f32; 5],
    car_grid: UniformGrid,
    obstacle_index: ObstacleIndex,
    /// `!frozen`, kept as a slice for [`MultiAgentEnv::active_agents`].
    active: Vec<bool>,
}

impl DubinsCar {
    /// A new env (call [`MultiAgentEnv::reset`] before stepping).
    pub fn new(cfg: DubinsConfig) -> Result<Self, EnvError> {
        cfg.validate()?;
        if cfg.car_radius >= cfg.sense_radius {
            return Err(EnvError::config("car_radius", cfg.car_radius, "must be smaller than sense_radius"));
        }
        if cfg.neighbours > 32 {
            return Err(EnvError::config("neighbours", cfg.neighbours, "at most 32"));
        }
        let n = cfg.agents;
        let n_obs = cfg.obstacle_count();
        let spec = EnvSpec {
            name: "dubins".into(),
            n_agents: n,
            obs_dim: cfg.obs_dim(),
            state_dim: 6 * n + 5 * n_obs,
            agent_state_dim: 6 * n + 5 * n_obs,
            action: ActionSpace::Continuous { dim: 2 },
            max_steps: cfg.max_steps,
            primary_metric: "reach_ratio".into(),
            selection_metric: "success_ratio".into(),
        };
        let sensors = Sensors::new(cfg.sense_radius, cfg.car_radius, cfg.neighbours, cfg.n_rays);
        let l = cfg.area_side();
        let car_grid = UniformGrid::new(Aabb2 { min: [-1.0, -1.0], max: [l + 1.0, l + 1.0] }, cfg.sense_radius);
        Ok(DubinsCar {
            obs: vec![0.0; n * spec.obs_dim],
            spec,
            sensors,
            st: EpisodeState::default(),
            u_ref: vec![[0.0; 2]; n],
            agent_rewards: vec![0.0; n],
            terms: [0.0; 5],
            car_grid,
            obstacle_index: ObstacleIndex::build(&[], cfg.sense_radius),
            active: vec![true; n],
            cfg,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DubinsConfig {
        &self.cfg
    }

    /// Car states.
    pub fn cars(&self) -> &[Car] {
        &self.st.cars
    }

    /// Goals.
    pub fn goals(&self) -> &[[f32; 2]] {
        &self.st.goals
    }

    /// Obstacles.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.st.obstacles
    }

    /// Places the cars at given states (tests and tools): re-senses, marks reached cars and
    /// freezes those within the freeze radius, as after a step.
    pub fn set_cars(&mut self, cars: Vec<Car>) {
        assert_eq!(cars.len(), self.spec.n_agents);
        self.st.cars = cars;
        self.refresh_after_move();
        let mut first = vec![false; self.spec.n_agents];
        self.update_goal_flags(&mut first);
    }

    fn goal_dist(&self, i: usize) -> f32 {
        let (c, g) = (&self.st.cars[i], self.st.goals[i]);
        (g[0] - c.x).hypot(g[1] - c.y)
    }

    /// Recomputes u_ref, the car grid, observations and collision flags for the current cars.
    fn refresh_after_move(&mut self) {
        self.st.sensed_v.clear();
        self.st.sensed_v.extend(self.st.cars.iter().map(|c| c.v));
        let r = self.cfg.sense_radius;
        for ((u, c), g) in self.u_ref.iter_mut().zip(&self.st.cars).zip(&self.st.goals) {
            *u = clip_control(nominal::u_ref(c, *g, r));
        }
        self.car_grid.rebuild_points(self.st.cars.iter().map(|c| c.pos()));
        let scene = Scene {
            cars: &self.st.cars,
            goals: &self.st.goals,
            u_ref: &self.u_ref,
            obstacles: &self.st.obstacles,
            obstacle_index: &self.obstacle_index,
            car_grid: &self.car_grid,
        };
        sense_all(&self.sensors, &scene, &mut self.obs, &mut self.st.collided_now);
        for (ever, &now) in self.st.metrics.collided.iter_mut().zip(&self.st.collided_now) {
            *ever |= now;
        }
    }

    /// Marks cars within reach (returns which reached for the first time) and freezes cars
    /// within the freeze radius.
    fn update_goal_flags(&mut self, first: &mut [bool]) {
        for i in 0..self.spec.n_agents {
            let d = self.goal_dist(i);
            first[i] = !self.st.metrics.reached[i] && d < self.cfg.reach_radius;
            self.st.metrics.reached[i] |= first[i];
            if d < self.cfg.freeze_radius && !self.st.frozen[i] {
                self.st.frozen[i] = true;
                self.st.cars[i].v = 0.0;
            }
            self.active[i] = !self.st.frozen[i];
        }
    }

    fn install(&mut self, st: EpisodeState) {
        self.obstacle_index = ObstacleIndex::build(&st.obstacles, self.cfg.sense_radius);
        let l = st.area.max(self.cfg.area_side());
        self.car_grid = UniformGrid::new(Aabb2 { min: [-1.0, -1.0], max: [l + 1.0, l + 1.0] }, self.cfg.sense_radius);
        self.st = st;
    }
}

impl MultiAgentEnv for DubinsCar {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut EnvRng) -> Result<(), EnvError> {
        let sc = sample_scenario(&self.cfg, rng)?;
        let n = self.spec.n_agents;
        self.install(EpisodeState {
            area: sc.area,
            obstacles: sc.obstacles,
            goals: sc.goals,
            cars: sc.starts,
            frozen: vec![false; n],
            collided_now: vec![false; n],
            u_applied: vec![[0.0; 2]; n],
            metrics: NavMetrics::new(n),
            t: 0,
            sensed_v: Vec::new(),
        });
        self.refresh_after_move();
        let mut first = vec![false; n];
        self.update_goal_flags(&mut first);
        self.agent_rewards.fill(0.0);
        self.terms = [0.0; 5];
        Ok(())
    }

    fn step(&mut self, actions: Actions<'_>, _rng: &mut EnvRng) -> Result<StepOutcome, EnvError> {
        let n = self.spec.n_agents;
        let Actions::Continuous(raw) = actions else {
            return Err(EnvError::BadAction("dubins takes continuous actions, got discrete ones".into()));
        };
        if raw.len() != 2 * n {
            return Err(EnvError::BadAction(format!("dubins with {n} cars needs {} floats, got {}", 2 * n, raw.len())));
        }
        if let Some(k) = raw.iter().position(|a| !a.is_finite()) {
            return Err(EnvError::BadAction(format!("action of car {} is not finite ({})", k / 2, raw[k])));
        }
        if self.st.t >= self.cfg.max_steps || self.st.frozen.iter().all(|&f| f) {
            return Err(EnvError::BadAction("the episode is over: reset first".into()));
        }
        let scale = self.cfg.action_scale;
        let driving: Vec<bool> = self.st.frozen.iter().map(|f| !f).collect();
        let d_before: Vec<f32> = (0..n).map(|i| self.goal_dist(i)).collect();
        let u_ref_before = self.u_ref.clone();
        for i in 0..n {
            if !driving[i] {
                self.st.u_applied[i] = [0.0; 2];
                continue;
            }
            let res = [scale * raw[2 * i].tanh(), scale * raw[2 * i + 1].tanh()];
            let u = match self.cfg.action {
                ActionMode::Residual => [u_ref_before[i][0] + res[0], u_ref_before[i][1] + res[1]],
                ActionMode::Direct => res,
            };
            let u = clip_control(u);
            self.st.u_applied[i] = u;
            self.st.cars[i] = euler_step(&self.st.cars[i], u, self.cfg.dt);
        }
        self.st.t += 1;
        self.refresh_after_move();
        let mut first = vec![false; n];
        self.update_goal_flags(&mut first);

        self.terms = [0.0; 5];
        let mut team = 0.0f32;
        let n_driving = driving.iter().filter(|&&d| d).count();
        for i in 0..n {
            if !driving[i] {
                self.agent_rewards[i] = 0.0;
                continue;
            }
            let t: RewardTerms = car_reward(
                &self.cfg.reward,
                &CarStep {
                    u: self.st.u_applied[i],
                    u_ref: u_ref_before[i],
                    d_before: d_before[i],
                    d_after: self.goal_dist(i),
                    first_reach: first[i],
                    collided: self.st.collided_now[i],
                },
            );
            self.agent_rewards[i] = t.total();
            team += t.total();
            for (acc, v) in self.terms.iter_mut().zip(t.values()) {
                *acc += v;
            }
        }
        let inv = 1.0 / n_driving.max(1) as f32;
        team *= inv;
        self.terms.iter_mut().for_each(|v| *v *= inv);
        let terminated = self.st.frozen.iter().all(|&f| f);
        let truncated = !terminated && self.st.t >= self.cfg.max_steps;
        Ok(StepOutcome { reward: team, terminated, truncated })
    }

    fn obs(&self) -> &[f32] {
        &self.obs
    }

    fn state(&self) -> Vec<f32> {
        let mut s = Vec::with_capacity(self.spec.state_dim);
        for (c, g) in self.st.cars.iter().zip(&self.st.goals) {
            s.extend_from_slice(&[c.x, c.y, c.theta, c.v, g[0], g[1]]);
        }
        for o in &self.st.obstacles {
            s.extend_from_slice(&[o.center[0], o.center[1], o.size[0], o.size[1], o.angle]);
        }
        s
    }

    fn active_agents(&self) -> &[bool] {
        &self.active
    }

    fn agent_rewards(&self) -> &[f32] {
        &self.agent_rewards
    }

    fn reward_terms(&self) -> Vec<(&'static str, f32)> {
        TERM_NAMES.iter().copied().zip(self.terms).collect()
    }

    fn metrics(&self) -> EpisodeMetrics {
        let m = &self.st.metrics;
        EpisodeMetrics(vec![
            ("reach_ratio".into(), m.reach_ratio()),
            ("safe_ratio".into(), m.safe_ratio()),
            ("success_ratio".into(), m.success_ratio()),
        ])
    }

    fn reference_actions(&self, out: ActionsMut<'_>) -> Result<(), EnvError> {
        let ActionsMut::Continuous(out) = out else {
            return Err(EnvError::BadAction("dubins takes continuous actions".into()));
        };
        let n = self.spec.n_agents;
        if out.len() != 2 * n {
            return Err(EnvError::BadAction(format!("need {} floats, got {}", 2 * n, out.len())));
        }
        match self.cfg.action {
            ActionMode::Residual => out.fill(0.0),
            ActionMode::Direct => {
                // The raw output whose squashed value is u_ref (as far as the scale allows).
                let s = self.cfg.action_scale;
                for (o, u) in out.chunks_mut(2).zip(&self.u_ref) {
                    o[0] = (u[0] / s).clamp(-0.999_999, 0.999_999).atanh();
                    o[1] = (u[1] / s).clamp(-0.999_999, 0.999_999).atanh();
                }
            }
        }
        Ok(())
    }

    fn record_header(&self) -> serde_json::Value {
        json!({
            "env": "dubins",
            "n_agents": self.spec.n_agents,
            "area": self.st.area,
            "dt": self.cfg.dt,
            "car_radius": self.cfg.car_radius,
            "sense_radius": self.cfg.sense_radius,
            "reach_radius": self.cfg.reach_radius,
            "max_steps": self.cfg.max_steps,
            "obstacles": self.st.obstacles.iter().map(|o| json!({"center": o.center, "size": o.size, "angle": o.angle})).collect::<Vec<_>>(),
            "goals": self.st.goals,
        })
    }

    fn record_frame(&self) -> serde_json::Value {
        let c = &self.st.cars;
        json!({
            "t": self.st.t,
            "x": c.iter().map(|c| c.x).collect::<Vec<_>>(),
            "y": c.iter().map(|c| c.y).collect::<Vec<_>>(),
            "theta": c.iter().map(|c| c.theta).collect::<Vec<_>>(),
            "v": c.iter().map(|c| c.v).collect::<Vec<_>>(),
            "u": self.st.u_applied,
            "reached": self.st.metrics.reached,
            "collided": self.st.collided_now,
        })
    }

    fn snapshot(&self) -> serde_json::Value {
        serde_json::to_value(&self.st).expect("episode state serialises")
    }

    fn restore(&mut self, snapshot: &serde_json::Value) -> Result<(), EnvError> {
        let mut st: EpisodeState =
            serde_json::from_value(snapshot.clone()).map_err(|e| EnvError::BadSnapshot(e.to_string()))?;
        let n = self.spec.n_agents;
        if st.cars.len() != n || st.goals.len() != n || st.frozen.len() != n {
            return Err(EnvError::BadSnapshot(format!("snapshot has {} cars, env has {n}", st.cars.len())));
        }
        st.obstacles.iter_mut().for_each(Obstacle::refresh);
        let collided_ever = st.metrics.collided.clone();
        let speeds: Vec<f32> = st.cars.iter().map(|c| c.v).collect();
        let sensed = std::mem::take(&mut st.sensed_v);
        if sensed.len() == n {
            for (c, &v) in st.cars.iter_mut().zip(&sensed) {
                c.v = v;
            }
        }
        self.install(st);
        self.refresh_after_move();
        for (c, v) in self.st.cars.iter_mut().zip(speeds) {
            c.v = v;
        }
        self.st.metrics.collided = collided_ever;
        for (a, f) in self.active.iter_mut().zip(&self.st.frozen) {
            *a = !f;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream_rng;

    fn run_episode(cfg: DubinsConfig, seed: u64, nominal: bool) -> (Vec<f32>, EpisodeMetrics, Vec<f32>) {
        let mut env = DubinsCar::new(cfg).unwrap();
        let mut rng = stream_rng(seed, "env", 0);
        env.reset(&mut rng).unwrap();
        let n = env.spec().n_agents;
        let mut a = vec![0.0; 2 * n];
        let mut rewards = vec![];
        loop {
            if nominal {
                env.reference_actions(ActionsMut::Continuous(&mut a)).unwrap();
            } else {
                a.iter_mut().enumerate().for_each(|(k, x)| *x = ((k * 7 + rewards.len() * 3) % 5) as f32 - 2.0);
            }
            let o = env.step(Actions::Continuous(&a), &mut rng).unwrap();
            rewards.push(o.reward);
            if o.finished() {
                break;
            }
        }
        (rewards, env.metrics(), env.obs().to_vec())
    }

    #[test]
    fn obs_width_is_82_for_every_population() {
        for n in [1, 8, 64, 300] {
            let mut env = DubinsCar::new(DubinsConfig::default().with_agents(n)).unwrap();
            env.reset(&mut stream_rng(1, "env", 0)).unwrap();
            assert_eq!(env.spec().obs_dim, 82);
            assert_eq!(env.obs().len(), 82 * n);
            assert!(env.obs().iter().all(|x| x.is_finite()));
        }
    }

    #[test]
    fn same_seed_same_episode() {
        let cfg = DubinsConfig::default().with_agents(16);
        let a = run_episode(cfg.clone(), 5, false);
        let b = run_episode(cfg.clone(), 5, false);
        assert_eq!(a, b);
        let c = run_episode(cfg, 6, false);
        assert_ne!(a.0, c.0);
    }

    #[test]
    fn nominal_policy_mostly_reaches_at_training_density() {
        let (rewards, m, _) = run_episode(DubinsConfig::default(), 11, true);
        assert!(m.get("reach_ratio").unwrap() >= 0.5, "{m:?}");
        assert!(rewards.iter().sum::<f32>() > 0.0);
    }

    #[test]
    fn placement_that_cannot_fit_is_a_clear_error() {
        let cfg =
            DubinsConfig { area: Some(0.3), placement_tries: 50, placement_restarts: 2, ..DubinsConfig::default() };
        let err = DubinsCar::new(cfg).unwrap().reset(&mut stream_rng(0, "env", 0)).unwrap_err();
        assert!(matches!(err, EnvError::PlacementFailed { .. }), "{err}");
        assert!(err.to_string().contains("area 0.3"), "{err}");
    }

    #[test]
    fn starts_and_goals_respect_the_distance_rules() {
        let cfg = DubinsConfig::default().with_agents(64);
        let mut env = DubinsCar::new(cfg.clone()).unwrap();
        env.reset(&mut stream_rng(3, "env", 0)).unwrap();
        let l = cfg.area_side();
        for (i, (c, g)) in env.cars().iter().zip(env.goals()).enumerate() {
            assert!((g[0] - c.x).hypot(g[1] - c.y) <= 3.0 + 1e-5);
            assert!((0.0..=l).contains(&g[0]) && (0.0..=l).contains(&g[1]));
            for o in env.obstacles() {
                assert!(o.distance(c.pos()) >= 0.2 && o.distance(*g) >= 0.2);
            }
            for (j, (c2, g2)) in env.cars().iter().zip(env.goals()).enumerate() {
                if i != j {
                    assert!((c.x - c2.x).hypot(c.y - c2.y) > 0.2);
                    assert!((g[0] - g2[0]).hypot(g[1] - g2[1]) > 0.2);
                }
            }
        }
    }

    #[test]
    fn reached_cars_freeze_and_earn_nothing() {
        let cfg = DubinsConfig { agents: 2, obstacles: Some(0), ..DubinsConfig::default() };
        let mut env = DubinsCar::new(cfg).unwrap();
        let mut rng = stream_rng(0, "env", 0);
        env.reset(&mut rng).unwrap();
        let g = env.goals().to_vec();
        let mut cars = env.cars().to_vec();
        cars[0] = Car { x: g[0][0] + 0.05, y: g[0][1], theta: 0.0, v: 0.3 };
        env.set_cars(cars);
        assert!(env.st.metrics.reached[0] && env.st.frozen[0] && env.cars()[0].v == 0.0);
        let before = env.cars()[0];
        let o = env.step(Actions::Continuous(&[3.0, 3.0, 0.0, 0.0]), &mut rng).unwrap();
        assert_eq!(env.cars()[0], before, "a frozen car does not move");
        assert_eq!(env.agent_rewards()[0], 0.0);
        assert!((o.reward - env.agent_rewards()[1]).abs() < 1e-6, "team reward is the mean over driving cars");
    }

    #[test]
    fn snapshot_restores_the_same_future() {
        let cfg = DubinsConfig::default().with_agents(8);
        let mut a = DubinsCar::new(cfg.clone()).unwrap();
        let mut rng = stream_rng(9, "env", 0);
        a.reset(&mut rng).unwrap();
        let act: Vec<f32> = (0..16).map(|k| (k as f32 * 0.37).sin()).collect();
        for _ in 0..10 {
            a.step(Actions::Continuous(&act), &mut rng).unwrap();
        }
        let snap = a.snapshot();
        let mut b = DubinsCar::new(cfg).unwrap();
        b.restore(&snap).unwrap();
        assert_eq!(a.obs(), b.obs());
        let mut rng_b = rng.clone();
        for _ in 0..20 {
            let oa = a.step(Actions::Continuous(&act), &mut rng).unwrap();
            let ob = b.step(Actions::Continuous(&act), &mut rng_b).unwrap();
            assert_eq!(oa, ob);
        }
        assert_eq!(a.obs(), b.obs());
        assert_eq!(a.metrics(), b.metrics());
    }

    #[test]
    fn bad_actions_are_errors() {
        let mut env = DubinsCar::new(DubinsConfig::default()).unwrap();
        let mut rng = stream_rng(0, "env", 0);
        env.reset(&mut rng).unwrap();
        assert!(env.step(Actions::Continuous(&[0.0; 3]), &mut rng).is_err());
        assert!(env.step(Actions::Discrete(&[0; 8]), &mut rng).is_err());
        let mut a = vec![0.0; 16];
        a[5] = f32::NAN;
        assert!(env.step(Actions::Continuous(&a), &mut rng).unwrap_err().to_string().contains("car 2"));
    }
}
