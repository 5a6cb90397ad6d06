//! Obstacles and start/goal sampling.
//!
//! GCBF+ rules without its origin artefact: starts >= `min_dist` from each other and from every
//! obstacle; goals the same among themselves, inside the area and within `max_travel` of their
//! start. Bounded retries, then a restart of the whole placement, then a clear error.

use parry2d::math::Vector;
use parry2d::query::{PointQuery, Ray, RayCast};
use parry2d::shape::Cuboid;
use rand::RngExt;
use serde::{Deserialize, Serialize};

use super::config::{DubinsConfig, MAX_PLACEMENT_DRAWS};
use super::dynamics::Car;
use super::sensing::ObstacleIndex;
use crate::error::EnvError;
use crate::grid::Aabb2;
use crate::rng::EnvRng;

/// An oriented rectangle obstacle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Obstacle {
    /// Centre.
    pub center: [f32; 2],
    /// Full side lengths (width along the local x axis, height along local y).
    pub size: [f32; 2],
    /// Rotation (rad).
    pub angle: f32,
    #[serde(skip)]
    rot: Option<(f32, f32)>,
}

impl Obstacle {
    /// A rectangle of full sides `size` centred at `center`, rotated by `angle`.
    pub fn new(center: [f32; 2], size: [f32; 2], angle: f32) -> Self {
        Obstacle { center, size, angle, rot: Some(angle.sin_cos()) }
    }

    #[inline]
    fn sin_cos(&self) -> (f32, f32) {
        self.rot.unwrap_or_else(|| self.angle.sin_cos())
    }

    /// Fills the cached rotation after deserialisation.
    pub fn refresh(&mut self) {
        self.rot = Some(self.angle.sin_cos());
    }

    /// The parry shape in the obstacle's own frame.
    #[inline]
    pub fn shape(&self) -> Cuboid {
        Cuboid::new(Vector::new(0.5 * self.size[0], 0.5 * self.size[1]))
    }

    /// Radius of the circle around the centre that holds the rectangle.
    #[inline]
    pub fn bounding_radius(&self) -> f32 {
        0.5 * (self.size[0] * self.size[0] + self.size[1] * self.size[1]).sqrt()
    }

    /// World point to the obstacle frame.
    #[inline]
    pub fn to_local(&self, p: [f32; 2]) -> Vector {
        let (s, c) = self.sin_cos();
        let (dx, dy) = (p[0] - self.center[0], p[1] - self.center[1]);
        Vector::new(c * dx + s * dy, -s * dx + c * dy)
    }

    /// World direction to the obstacle frame.
    #[inline]
    pub fn dir_to_local(&self, d: [f32; 2]) -> Vector {
        let (s, c) = self.sin_cos();
        Vector::new(c * d[0] + s * d[1], -s * d[0] + c * d[1])
    }

    /// Distance from a point to the rectangle (0 inside), by parry's point query.
    #[inline]
    pub fn distance(&self, p: [f32; 2]) -> f32 {
        self.shape().distance_to_local_point(self.to_local(p), true)
    }

    /// Distance along a ray from `origin` in unit direction `dir` to the rectangle, if it is
    /// hit within `max_toi` (0 when the origin is inside), by parry's ray cast.
    #[inline]
    pub fn cast(&self, origin: [f32; 2], dir: [f32; 2], max_toi: f32) -> Option<f32> {
        let ray = Ray::new(self.to_local(origin), self.dir_to_local(dir));
        self.shape().cast_local_ray(&ray, max_toi, true)
    }

    /// World-frame bounding box.
    pub fn aabb(&self) -> Aabb2 {
        let (s, c) = self.sin_cos();
        let (hw, hh) = (0.5 * self.size[0], 0.5 * self.size[1]);
        let ex = (c * hw).abs() + (s * hh).abs();
        let ey = (s * hw).abs() + (c * hh).abs();
        Aabb2 { min: [self.center[0] - ex, self.center[1] - ey], max: [self.center[0] + ex, self.center[1] + ey] }
    }

    /// The four corners, counter-clockwise (for drawing).
    pub fn corners(&self) -> [[f32; 2]; 4] {
        let (s, c) = self.sin_cos();
        let (hw, hh) = (0.5 * self.size[0], 0.5 * self.size[1]);
        [(-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh)]
            .map(|(lx, ly)| [self.center[0] + c * lx - s * ly, self.center[1] + s * lx + c * ly])
    }
}

/// A sampled episode layout.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    /// Side of the square area `[0, l]^2`.
    pub area: f32,
    /// Obstacles.
    pub obstacles: Vec<Obstacle>,
    /// Initial car states (v = 0).
    pub starts: Vec<Car>,
    /// Goals.
    pub goals: Vec<[f32; 2]>,
}

/// Incremental bucket grid of accepted points, for the "at least `min_dist` apart" tests.
struct PointBuckets {
    inv: f32,
    n: usize,
    cells: Vec<Vec<[f32; 2]>>,
}

impl PointBuckets {
    fn new(area: f32, cell: f32) -> Self {
        let n = ((area / cell).ceil() as usize).clamp(1, 2048);
        PointBuckets { inv: n as f32 / area, n, cells: vec![Vec::new(); n * n] }
    }

    fn cell(&self, v: f32) -> usize {
        ((v * self.inv).floor().max(0.0) as usize).min(self.n - 1)
    }

    /// Is any stored point within distance `<= r` of `p` (r at most one cell)?
    fn any_within(&self, p: [f32; 2], r: f32) -> bool {
        let (cx, cy) = (self.cell(p[0]), self.cell(p[1]));
        for y in cy.saturating_sub(1)..=(cy + 1).min(self.n - 1) {
            for x in cx.saturating_sub(1)..=(cx + 1).min(self.n - 1) {
                for q in &self.cells[y * self.n + x] {
                    if (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) <= r * r {
                        return true;
                    }
                }
            }
        }
        false
    }

    fn insert(&mut self, p: [f32; 2]) {
        let c = self.cell(p[1]) * self.n + self.cell(p[0]);
        self.cells[c].push(p);
    }
}

/// Samples `count` obstacles in `[0, l]^2`.
pub fn sample_obstacles(cfg: &DubinsConfig, area: f32, count: usize, rng: &mut EnvRng) -> Vec<Obstacle> {
    let [lo, hi] = cfg.obstacle_size;
    (0..count)
        .map(|_| {
            let center = [rng.random_range(0.0..area), rng.random_range(0.0..area)];
            let size = [uniform(rng, lo, hi), uniform(rng, lo, hi)];
            let angle = rng.random_range(0.0..std::f32::consts::TAU);
            Obstacle::new(center, size, angle)
        })
        .collect()
}

fn uniform(rng: &mut EnvRng, lo: f32, hi: f32) -> f32 {
    if hi > lo { rng.random_range(lo..hi) } else { lo }
}

/// Samples obstacles, starts and goals for one episode.
pub fn sample_scenario(cfg: &DubinsConfig, rng: &mut EnvRng) -> Result<Scenario, EnvError> {
    sample_scenario_within(cfg, rng, MAX_PLACEMENT_DRAWS)
}

/// [`sample_scenario`] reporting failure after `max_draws` placement draws in all.
fn sample_scenario_within(cfg: &DubinsConfig, rng: &mut EnvRng, max_draws: usize) -> Result<Scenario, EnvError> {
    let n = cfg.agents;
    let area = cfg.area_side();
    let md = cfg.min_dist;
    let mut total_tries = 0usize;
    'restarts: for _restart in 0..=cfg.placement_restarts {
        let obstacles = sample_obstacles(cfg, area, cfg.obstacle_count(), rng);
        let index = ObstacleIndex::build(&obstacles, md.max(1e-3));
        let clear = |p: [f32; 2]| index.candidates(p).iter().all(|&k| obstacles[k as usize].distance(p) >= md);
        let cell = md.max(area / 2048.0).max(1e-3);
        let (mut start_b, mut goal_b) = (PointBuckets::new(area, cell), PointBuckets::new(area, cell));
        let mut starts = Vec::with_capacity(n);
        let mut goals = Vec::with_capacity(n);
        let mut failed = false;
        'agents: for _ in 0..n {
            let mut start = None;
            for _ in 0..cfg.placement_tries {
                if total_tries == max_draws {
                    break 'restarts;
                }
                total_tries += 1;
                let p = [rng.random_range(0.0..area), rng.random_range(0.0..area)];
                if !start_b.any_within(p, md) && clear(p) {
                    start = Some(p);
                    break;
                }
            }
            let Some(s) = start else {
                failed = true;
                break 'agents;
            };
            let mut goal = None;
            for _ in 0..cfg.placement_tries {
                if total_tries == max_draws {
                    break 'restarts;
                }
                total_tries += 1;
                let g = match cfg.max_travel {
                    Some(mt) => [s[0] + rng.random_range(-mt..mt), s[1] + rng.random_range(-mt..mt)],
                    None => [rng.random_range(0.0..area), rng.random_range(0.0..area)],
                };
                let inside = (0.0..=area).contains(&g[0]) && (0.0..=area).contains(&g[1]);
                let close = cfg.max_travel.is_none_or(|mt| (g[0] - s[0]).hypot(g[1] - s[1]) <= mt);
                if inside && close && !goal_b.any_within(g, md) && clear(g) {
                    goal = Some(g);
                    break;
                }
            }
            let Some(g) = goal else {
                failed = true;
                break 'agents;
            };
            start_b.insert(s);
            goal_b.insert(g);
            let theta = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
            starts.push(Car { x: s[0], y: s[1], theta, v: 0.0 });
            goals.push(g);
        }
        if !failed {
            return Ok(Scenario { area, obstacles, starts, goals });
        }
    }
    Err(EnvError::PlacementFailed {
        what: format!("{n} cars (starts and goals >= {md} apart and from {} obstacles)", cfg.obstacle_count()),
        tries: total_tries,
        hint: format!("area {area} is too small: raise `area`, or lower `agents`, `obstacles` or `min_dist`"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An infeasible placement stops at the total draw budget however many tries and restarts
    /// the config allows, and says how many draws it made.
    #[test]
    fn an_infeasible_placement_stops_at_the_draw_budget() {
        let cfg = DubinsConfig {
            area: Some(0.3),
            placement_tries: 10_000,
            placement_restarts: 999,
            ..DubinsConfig::default()
        };
        cfg.validate().unwrap();
        let err = sample_scenario_within(&cfg, &mut crate::rng::stream_rng(0, "env", 0), 50_000).unwrap_err();
        match err {
            EnvError::PlacementFailed { tries, .. } => assert_eq!(tries, 50_000),
            e => panic!("{e}"),
        }
        let too_many = DubinsConfig { placement_tries: 10_000, placement_restarts: 1000, ..DubinsConfig::default() };
        let e = too_many.validate().unwrap_err().to_string();
        assert!(e.contains("placement_tries") && e.contains("1001"), "{e}");
    }

    #[test]
    fn obstacle_queries_match_geometry() {
        // A 0.4 x 0.2 rectangle rotated by 90 degrees: 0.2 wide along x, 0.4 tall along y.
        let o = Obstacle::new([1.0, 1.0], [0.4, 0.2], std::f32::consts::FRAC_PI_2);
        assert!(o.distance([1.0, 1.15]) == 0.0, "inside");
        assert!((o.distance([1.3, 1.0]) - 0.2).abs() < 1e-5);
        assert!((o.distance([1.0, 1.5]) - 0.3).abs() < 1e-5);
        // Ray from the left along +x hits the face at x = 0.9.
        let t = o.cast([0.5, 1.0], [1.0, 0.0], 1.0).unwrap();
        assert!((t - 0.4).abs() < 1e-5, "{t}");
        assert!(o.cast([0.5, 1.0], [-1.0, 0.0], 1.0).is_none());
        assert_eq!(o.cast([1.0, 1.0], [1.0, 0.0], 1.0), Some(0.0), "origin inside");
        let b = o.aabb();
        assert!((b.min[0] - 0.9).abs() < 1e-5 && (b.max[1] - 1.2).abs() < 1e-5);
    }
}
