//! DubinsCar configuration: every number of the design note is a default here, not a constant.

use serde::{Deserialize, Serialize};

use crate::error::EnvError;

/// How the policy output becomes the applied control.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ActionMode {
    /// `u = u_ref + scale * tanh(output)`: the policy learns a residual on the nominal controller.
    #[default]
    Residual,
    /// `u = scale * tanh(output)`: no nominal controller (ablation).
    Direct,
}

/// Which setting the defaults follow (`scenario = "..."` in `[env]`). A preset only fills keys
/// the config leaves out: an explicit key always wins.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ScenarioPreset {
    /// Ours: residual actions, N obstacles at N cars, trips of at most 3, cars stop at the
    /// reach radius.
    #[default]
    Srsv,
    /// The SrSv paper's and GCBF+'s stated settings wherever ours differ ([`PAPER_SETTINGS`]).
    Paper,
}

/// One key a preset sets: the dotted `[env]` key, its value, and the source that states it.
pub struct PresetValue {
    /// Key inside `[env]`.
    pub key: &'static str,
    /// The value (as it is written in TOML).
    pub value: PresetScalar,
    /// Where the setting comes from.
    pub why: &'static str,
}

/// A preset value: the few kinds `[env]` keys take.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PresetScalar {
    /// A string (an enum variant).
    Str(&'static str),
    /// An integer.
    Int(i64),
    /// A float.
    Float(f64),
}

/// The `paper` scenario: where the SrSv paper or GCBF+ (`gcbfplus/env/dubins_car.py`, `test.py`)
/// state a setting that differs from ours. Everything else (area 4 at 8 cars, dt 0.03, radius
/// 0.05, sensing 0.5, 32 rays, 256 steps, obstacle sizes, reach within 0.1 at any step) is the
/// same in both; the observation and the reward stay ours (the paper gives neither in full).
pub const PAPER_SETTINGS: &[PresetValue] = &[
    PresetValue {
        key: "action",
        value: PresetScalar::Str("direct"),
        why: "SrSv paper: the action is a = [omega, v_dot] (no nominal controller)",
    },
    PresetValue {
        key: "obstacles",
        value: PresetScalar::Int(8),
        why: "SrSv paper: 8-1024 agents and 8 obstacles (GCBF+ trains 8 cars with 8 obstacles)",
    },
    PresetValue {
        key: "freeze_radius",
        value: PresetScalar::Float(0.025),
        why: "GCBF+: a car stops for good within 0.5 r = 0.025 of its goal",
    },
    PresetValue {
        key: "max_travel",
        value: PresetScalar::Float(4.0),
        why: "GCBF+: goals anywhere in the 4 x 4 training area; bounded by that side (test.py --max-travel) so \
              trips at larger areas keep the training lengths",
    },
];

impl PresetScalar {
    /// The value as JSON (for deserialising it into a config).
    pub fn to_json(self) -> serde_json::Value {
        match self {
            PresetScalar::Str(x) => x.into(),
            PresetScalar::Int(x) => x.into(),
            PresetScalar::Float(x) => x.into(),
        }
    }
}

impl ScenarioPreset {
    /// The keys this preset sets where a config is silent.
    pub fn settings(self) -> &'static [PresetValue] {
        match self {
            ScenarioPreset::Srsv => &[],
            ScenarioPreset::Paper => PAPER_SETTINGS,
        }
    }

    /// The name written in configs.
    pub fn name(self) -> &'static str {
        match self {
            ScenarioPreset::Srsv => "srsv",
            ScenarioPreset::Paper => "paper",
        }
    }
}

/// Reward weights (per agent and step, see [`super::reward`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Weight of `-|u - u_ref|^2`.
    pub nominal: f32,
    /// Weight of the progress `d_t - d_{t+1}` toward the goal.
    pub progress: f32,
    /// Bonus the first time a car comes within `reach_radius` of its goal.
    pub reach: f32,
    /// Penalty for each step a car is in collision.
    pub collision: f32,
    /// Penalty per step while driving.
    pub time: f32,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig { nominal: 0.1, progress: 10.0, reach: 5.0, collision: 2.0, time: 0.005 }
    }
}

/// DubinsCar configuration (`[env]` with `name = "dubins"`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DubinsConfig {
    /// The setting the other keys' defaults follow (filled in when the config is loaded).
    pub scenario: ScenarioPreset,
    /// Number of cars N.
    pub agents: usize,
    /// Side of the square area; default `4 * sqrt(N / 8)` (the training density at every N).
    pub area: Option<f32>,
    /// Number of obstacles; default N.
    pub obstacles: Option<usize>,
    /// Episode length in steps (then truncated).
    pub max_steps: usize,
    /// Largest start-to-goal distance; `None` samples goals anywhere in the area.
    pub max_travel: Option<f32>,
    /// Residual on u_ref (default) or direct control.
    pub action: ActionMode,
    /// Scale of the tanh-squashed policy output.
    pub action_scale: f32,
    /// Euler step.
    pub dt: f32,
    /// Car radius r (collision: centres closer than 2r, or a rectangle within r).
    pub car_radius: f32,
    /// Sensing radius R for neighbours and LiDAR.
    pub sense_radius: f32,
    /// World-frame LiDAR rays.
    pub n_rays: usize,
    /// Nearest neighbours in the observation.
    pub neighbours: usize,
    /// Obstacle side lengths are drawn from U(min, max).
    pub obstacle_size: [f32; 2],
    /// Minimum distance between starts, between goals, and from either to an obstacle.
    pub min_dist: f32,
    /// A car has reached its goal within this distance.
    pub reach_radius: f32,
    /// A car stops for good within this distance of its goal (GCBF+ uses 0.025).
    pub freeze_radius: f32,
    /// Tries per start and per goal before the whole placement restarts.
    pub placement_tries: usize,
    /// Placement restarts before giving up with an error.
    pub placement_restarts: usize,
    /// Reward weights.
    pub reward: RewardConfig,
}

impl Default for DubinsConfig {
    fn default() -> Self {
        DubinsConfig {
            scenario: ScenarioPreset::Srsv,
            agents: 8,
            area: None,
            obstacles: None,
            max_steps: 256,
            max_travel: Some(3.0),
            action: ActionMode::Residual,
            action_scale: 2.0,
            dt: 0.03,
            car_radius: 0.05,
            sense_radius: 0.5,
            n_rays: 32,
            neighbours: 8,
            obstacle_size: [0.1, 0.6],
            min_dist: 0.2,
            reach_radius: 0.1,
            freeze_radius: 0.1,
            placement_tries: 1024,
            placement_restarts: 16,
            reward: RewardConfig::default(),
        }
    }
}

/// Speed limit |v| <= 0.8 (GCBF+ state clip).
pub const V_MAX: f32 = 0.8;
/// At most this many placement draws per car over every restart (`placement_tries` x
/// (`placement_restarts` + 1)); the defaults use 17,408.
pub const MAX_PLACEMENT_DRAWS_PER_CAR: usize = 10_000_000;
/// At most this many placement draws for one episode's scenario, whatever the population: a
/// placement that needs more is reported as failed (about a minute of draws; a feasible
/// placement of 2^20 cars needs a few million).
pub const MAX_PLACEMENT_DRAWS: usize = 1_000_000_000;
/// Control limit |u| <= 3 per component (GCBF+ action clip).
pub const U_MAX: f32 = 3.0;

impl DubinsConfig {
    /// The defaults of `preset` (for code; configs get the same values when they are loaded):
    /// its settings deserialised as `[env]` keys, so the table is the only description.
    pub fn preset(preset: ScenarioPreset) -> Self {
        let mut keys = serde_json::Map::new();
        keys.insert("scenario".into(), preset.name().into());
        for p in preset.settings() {
            keys.insert(p.key.into(), p.value.to_json());
        }
        serde_json::from_value(keys.into()).expect("every preset key is a DubinsConfig field")
    }

    /// The config for `n` cars with every size scaled as the defaults scale.
    pub fn with_agents(mut self, n: usize) -> Self {
        self.agents = n;
        self
    }

    /// Area side in use: the configured one, or `4 * sqrt(N / 8)`.
    pub fn area_side(&self) -> f32 {
        self.area.unwrap_or_else(|| 4.0 * (self.agents as f32 / 8.0).sqrt())
    }

    /// Obstacle count in use: the configured one, or N.
    pub fn obstacle_count(&self) -> usize {
        self.obstacles.unwrap_or(self.agents)
    }

    /// Observation width: self 7 + goal 3 + 5 per neighbour + one per ray (82 by default).
    pub fn obs_dim(&self) -> usize {
        7 + 3 + 5 * self.neighbours + self.n_rays
    }

    /// Checks every value; the error names the key and the value.
    pub fn validate(&self) -> Result<(), EnvError> {
        let pos = |key: &str, v: f32| {
            if v.is_finite() && v > 0.0 { Ok(()) } else { Err(EnvError::config(key, v, "must be a positive number")) }
        };
        if self.agents == 0 {
            return Err(EnvError::config("agents", 0, "need at least one car"));
        }
        // Bounds that keep a typo from allocating or looping for ever (far above any real use).
        for (key, v, max) in [
            ("agents", self.agents, 1usize << 20),
            ("obstacles", self.obstacles.unwrap_or(0), 1 << 20),
            ("max_steps", self.max_steps, 10_000_000),
            ("n_rays", self.n_rays, 4096),
            ("neighbours", self.neighbours, 1024),
            ("placement_tries", self.placement_tries, 10_000_000),
            ("placement_restarts", self.placement_restarts, 10_000),
        ] {
            if v > max {
                return Err(EnvError::config(key, v, format!("must be at most {max}")));
            }
        }
        if let Some(a) = self.area {
            pos("area", a)?;
        }
        if self.max_steps == 0 {
            return Err(EnvError::config("max_steps", 0, "must be at least 1"));
        }
        if let Some(t) = self.max_travel {
            pos("max_travel", t)?;
            if t <= self.min_dist {
                return Err(EnvError::config("max_travel", t, "must exceed min_dist"));
            }
        }
        pos("action_scale", self.action_scale)?;
        pos("dt", self.dt)?;
        pos("car_radius", self.car_radius)?;
        pos("sense_radius", self.sense_radius)?;
        if self.n_rays == 0 {
            return Err(EnvError::config("n_rays", 0, "must be at least 1"));
        }
        let [lo, hi] = self.obstacle_size;
        pos("obstacle_size[0]", lo)?;
        if !(hi.is_finite() && hi >= lo) {
            return Err(EnvError::config("obstacle_size", format!("[{lo}, {hi}]"), "need 0 < min <= max"));
        }
        if !(self.min_dist.is_finite() && self.min_dist >= 0.0) {
            return Err(EnvError::config("min_dist", self.min_dist, "must be >= 0"));
        }
        pos("reach_radius", self.reach_radius)?;
        if !(self.freeze_radius.is_finite() && self.freeze_radius >= 0.0) {
            return Err(EnvError::config("freeze_radius", self.freeze_radius, "must be >= 0"));
        }
        if self.placement_tries == 0 {
            return Err(EnvError::config("placement_tries", 0, "must be at least 1"));
        }
        // An infeasible placement costs placement_tries x (placement_restarts + 1) draws per car
        // before it is reported: bounded so that it is reported in seconds, not hours.
        let per_car = self.placement_tries.saturating_mul(self.placement_restarts + 1);
        if per_car > MAX_PLACEMENT_DRAWS_PER_CAR {
            return Err(EnvError::config(
                "placement_tries",
                self.placement_tries,
                format!(
                    "times placement_restarts + 1 ({}) must be at most {MAX_PLACEMENT_DRAWS_PER_CAR}",
                    self.placement_restarts + 1
                ),
            ));
        }
        let w = &self.reward;
        for (k, v) in [
            ("reward.nominal", w.nominal),
            ("reward.progress", w.progress),
            ("reward.reach", w.reach),
            ("reward.collision", w.collision),
            ("reward.time", w.time),
        ] {
            if !v.is_finite() {
                return Err(EnvError::config(k, v, "must be finite"));
            }
        }
        Ok(())
    }
}
