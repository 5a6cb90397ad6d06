//! Per-car sensing: the 82-float observation, LiDAR and collision flags.
//!
//! Every query goes through a spatial grid: cars through [`UniformGrid::rebuild_points`] each
//! step, obstacles through an [`ObstacleIndex`] built once per episode. LiDAR casts a ray
//! against an obstacle only when the ray lies inside the angular shadow of the obstacle's
//! bounding circle, so a car with no obstacle in range costs no ray casts at all.

use rayon::prelude::*;

use super::config::{U_MAX, V_MAX};
use super::dynamics::Car;
use super::scenario::Obstacle;
use crate::grid::{Aabb2, UniformGrid};

/// Above this many cars, sensing runs in parallel over cars (results are identical).
pub const PARALLEL_SENSING_MIN_CARS: usize = 256;

/// Obstacles registered in a grid with a margin: a point query returns every obstacle whose
/// rectangle may lie within `margin` of the point.
#[derive(Clone, Debug)]
pub struct ObstacleIndex {
    grid: UniformGrid,
    empty: bool,
}

impl ObstacleIndex {
    /// Indexes `obstacles` for queries up to distance `margin`.
    pub fn build(obstacles: &[Obstacle], margin: f32) -> Self {
        let boxes: Vec<Aabb2> = obstacles.iter().map(|o| o.aabb().expanded(margin)).collect();
        let Some(domain) = boxes.iter().copied().reduce(|a, b| a.union(&b)) else {
            return ObstacleIndex { grid: UniformGrid::new(Aabb2 { min: [0.0; 2], max: [1.0; 2] }, 1.0), empty: true };
        };
        let mut grid = UniformGrid::new(domain, margin.max(0.25));
        grid.rebuild_boxes(&boxes);
        ObstacleIndex { grid, empty: false }
    }

    /// Obstacles that may lie within the margin of `p` (a superset; filter by distance).
    #[inline]
    pub fn candidates(&self, p: [f32; 2]) -> &[u32] {
        if self.empty {
            return &[];
        }
        let (cx, cy) = self.grid.cell_of(p);
        self.grid.cell_items(cx, cy)
    }
}

/// Geometry constants of the sensors.
#[derive(Clone, Debug)]
pub struct Sensors {
    /// Sensing radius R.
    pub radius: f32,
    /// Car radius r.
    pub car_radius: f32,
    /// Nearest neighbours kept, K.
    pub neighbours: usize,
    /// Unit ray directions, ray k at world angle `-pi + 2 pi k / n_rays`.
    pub rays: Vec<[f32; 2]>,
}

impl Sensors {
    /// Sensors with `n_rays` world-frame rays.
    pub fn new(radius: f32, car_radius: f32, neighbours: usize, n_rays: usize) -> Self {
        let rays = (0..n_rays)
            .map(|k| {
                let a = -std::f32::consts::PI + std::f32::consts::TAU * k as f32 / n_rays as f32;
                let (s, c) = a.sin_cos();
                [c, s]
            })
            .collect();
        Sensors { radius, car_radius, neighbours, rays }
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        10 + 5 * self.neighbours + self.rays.len()
    }
}

/// Everything sensing reads, for one time step.
pub struct Scene<'a> {
    /// Car states.
    pub cars: &'a [Car],
    /// Goals.
    pub goals: &'a [[f32; 2]],
    /// Nominal control at the current state (part of the observation).
    pub u_ref: &'a [[f32; 2]],
    /// Obstacles.
    pub obstacles: &'a [Obstacle],
    /// Obstacle index with margin >= the sensing radius.
    pub obstacle_index: &'a ObstacleIndex,
    /// Car grid with cells >= the sensing radius, rebuilt on `cars`.
    pub car_grid: &'a UniformGrid,
}

/// Senses every car: writes `obs` (`[n * obs_dim]`) and `collided` (`[n]`).
pub fn sense_all(s: &Sensors, scene: &Scene<'_>, obs: &mut [f32], collided: &mut [bool]) {
    let d = s.obs_dim();
    let n = scene.cars.len();
    debug_assert_eq!(obs.len(), n * d);
    if n >= PARALLEL_SENSING_MIN_CARS {
        obs.par_chunks_mut(d)
            .zip(collided.par_iter_mut())
            .enumerate()
            .for_each(|(i, (row, c))| *c = sense_car(s, scene, i, row));
    } else {
        for (i, (row, c)) in obs.chunks_mut(d).zip(collided.iter_mut()).enumerate() {
            *c = sense_car(s, scene, i, row);
        }
    }
}

/// Senses car `i`: fills its observation row and returns whether it is in collision.
///
/// Row layout (82 floats by default):
/// - `[0..7]` self: `v cos / 0.8, v sin / 0.8, cos, sin, v / 0.8, u_ref / 3` (2);
/// - `[7..10]` goal: offset clipped to length R, divided by R (2); `min(d, 4) / 4`;
/// - `[10..10+5K]` the K nearest cars within R, nearest first: relative position / R (2),
///   relative velocity / 1.6 (2), valid flag; zeros when fewer;
/// - last `n_rays`: LiDAR distance / R, 1 = nothing within R, 0 = inside an obstacle.
pub fn sense_car(s: &Sensors, scene: &Scene<'_>, i: usize, row: &mut [f32]) -> bool {
    let car = &scene.cars[i];
    let p = car.pos();
    let (sin, cos) = car.theta.sin_cos();
    let vel = [car.v * cos, car.v * sin];
    let r = s.radius;
    let inv_r = 1.0 / r;

    // Self.
    let u = scene.u_ref[i];
    row[..7].copy_from_slice(&[vel[0] / V_MAX, vel[1] / V_MAX, cos, sin, car.v / V_MAX, u[0] / U_MAX, u[1] / U_MAX]);

    // Goal.
    let g = scene.goals[i];
    let (gx, gy) = (g[0] - p[0], g[1] - p[1]);
    let gd = (gx * gx + gy * gy).sqrt();
    let k = if gd > r { r / gd } else { 1.0 };
    row[7] = gx * k * inv_r;
    row[8] = gy * k * inv_r;
    row[9] = gd.min(4.0) / 4.0;

    // Neighbours and car-car collision.
    let kmax = s.neighbours;
    let mut best: [(f32, u32); 32] = [(f32::INFINITY, u32::MAX); 32];
    let kcap = kmax.min(32);
    let mut found = 0usize;
    let mut collided = false;
    let coll2 = (2.0 * s.car_radius) * (2.0 * s.car_radius);
    let r2 = r * r;
    scene.car_grid.for_each_near(p, |j| {
        if j as usize == i {
            return;
        }
        let q = &scene.cars[j as usize];
        let d2 = (q.x - p[0]) * (q.x - p[0]) + (q.y - p[1]) * (q.y - p[1]);
        if d2 < coll2 {
            collided = true;
        }
        if d2 < r2 && kcap > 0 {
            insert_nearest(&mut best[..kcap], &mut found, (d2, j));
        }
    });
    let nb = &mut row[10..10 + 5 * kmax];
    nb.fill(0.0);
    for (slot, &(_, j)) in nb.chunks_mut(5).zip(best[..found].iter()) {
        let q = &scene.cars[j as usize];
        let qv = q.velocity();
        slot.copy_from_slice(&[
            (q.x - p[0]) * inv_r,
            (q.y - p[1]) * inv_r,
            (qv[0] - vel[0]) / (2.0 * V_MAX),
            (qv[1] - vel[1]) / (2.0 * V_MAX),
            1.0,
        ]);
    }

    // Obstacles: collision and LiDAR.
    let lidar = &mut row[10 + 5 * kmax..];
    lidar.fill(r);
    let n_rays = s.rays.len();
    let step = std::f32::consts::TAU / n_rays as f32;
    for &k in scene.obstacle_index.candidates(p) {
        let o = &scene.obstacles[k as usize];
        let (dx, dy) = (o.center[0] - p[0], o.center[1] - p[1]);
        let dc = (dx * dx + dy * dy).sqrt();
        let rho = o.bounding_radius();
        if dc - rho >= r {
            continue; // out of sensing range and of collision range (r_car < R)
        }
        if o.distance(p) < s.car_radius {
            collided = true;
        }
        if dc <= rho {
            for (ray, dist) in s.rays.iter().zip(lidar.iter_mut()) {
                if let Some(t) = o.cast(p, *ray, *dist) {
                    *dist = t;
                }
            }
        } else {
            // Rays whose angle lies within the shadow [phi - alpha, phi + alpha] of the circle.
            let alpha = (rho / dc).asin();
            let phi = dy.atan2(dx);
            let eps = 1e-4;
            let k0 = ((phi - alpha + std::f32::consts::PI) / step - eps).ceil() as i64;
            let k1 = ((phi + alpha + std::f32::consts::PI) / step + eps).floor() as i64;
            for kk in k0..=k1 {
                let idx = kk.rem_euclid(n_rays as i64) as usize;
                if let Some(t) = o.cast(p, s.rays[idx], lidar[idx]) {
                    lidar[idx] = t;
                }
            }
        }
    }
    for d in lidar.iter_mut() {
        *d *= inv_r;
    }
    collided
}

/// Keeps the `best.len()` smallest `(d2, j)` pairs, sorted, ties broken by index.
#[inline]
fn insert_nearest(best: &mut [(f32, u32)], found: &mut usize, item: (f32, u32)) {
    let cap = best.len();
    let less = |a: &(f32, u32), b: &(f32, u32)| a.0 < b.0 || (a.0 == b.0 && a.1 < b.1);
    if *found == cap && !less(&item, &best[cap - 1]) {
        return;
    }
    let mut pos = (*found).min(cap - 1);
    if *found < cap {
        *found += 1;
    }
    while pos > 0 && less(&item, &best[pos - 1]) {
        best[pos] = best[pos - 1];
        pos -= 1;
    }
    best[pos] = item;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dubins::DubinsConfig;
    use crate::dubins::scenario::sample_obstacles;
    use crate::rng::stream_rng;
    use proptest::prelude::*;
    use rand::RngExt;

    /// The all-pairs reference the grid path must equal.
    fn brute_force(s: &Sensors, scene: &Scene<'_>, i: usize) -> (Vec<u32>, Vec<f32>, bool) {
        let p = scene.cars[i].pos();
        let mut nb: Vec<(f32, u32)> = scene
            .cars
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != i)
            .map(|(j, q)| ((q.x - p[0]).powi(2) + (q.y - p[1]).powi(2), j as u32))
            .collect();
        let collided_cars = nb.iter().any(|&(d2, _)| d2 < (2.0 * s.car_radius).powi(2));
        nb.retain(|&(d2, _)| d2 < s.radius * s.radius);
        nb.sort_by(|a, b| a.partial_cmp(b).unwrap());
        nb.truncate(s.neighbours);
        let lidar = s
            .rays
            .iter()
            .map(|&ray| {
                scene.obstacles.iter().filter_map(|o| o.cast(p, ray, s.radius)).fold(s.radius, f32::min) / s.radius
            })
            .collect();
        let collided_obs = scene.obstacles.iter().any(|o| o.distance(p) < s.car_radius);
        (nb.into_iter().map(|x| x.1).collect(), lidar, collided_cars || collided_obs)
    }

    fn scene_parts(seed: u64, n: usize, n_obs: usize, area: f32) -> (Vec<Car>, Vec<Obstacle>) {
        let mut rng = stream_rng(seed, "test", 0);
        let cfg = DubinsConfig::default();
        let obstacles = sample_obstacles(&cfg, area, n_obs, &mut rng);
        // Cars anywhere, including outside the area and inside obstacles.
        let cars = (0..n)
            .map(|_| Car {
                x: rng.random_range(-0.5..area + 0.5),
                y: rng.random_range(-0.5..area + 0.5),
                theta: rng.random_range(-3.0..3.0),
                v: rng.random_range(-0.8..0.8),
            })
            .collect();
        (cars, obstacles)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn grid_queries_equal_brute_force(seed in 0u64..1_000_000, n in 1usize..120, n_obs in 0usize..40, area in 0.5f32..6.0) {
            let (cars, obstacles) = scene_parts(seed, n, n_obs, area);
            let s = Sensors::new(0.5, 0.05, 8, 32);
            let goals: Vec<[f32; 2]> = cars.iter().map(|c| [c.x + 0.3, c.y]).collect();
            let u_ref = vec![[0.0; 2]; n];
            let index = ObstacleIndex::build(&obstacles, s.radius);
            let mut grid = UniformGrid::new(Aabb2 { min: [0.0; 2], max: [area; 2] }, s.radius);
            grid.rebuild_points(cars.iter().map(|c| c.pos()));
            let scene = Scene { cars: &cars, goals: &goals, u_ref: &u_ref, obstacles: &obstacles, obstacle_index: &index, car_grid: &grid };
            let d = s.obs_dim();
            let mut row = vec![0.0; d];
            for i in 0..n {
                let coll = sense_car(&s, &scene, i, &mut row);
                let (nb, lidar, coll_ref) = brute_force(&s, &scene, i);
                prop_assert_eq!(coll, coll_ref, "collision of car {}", i);
                for (k, &j) in nb.iter().enumerate() {
                    let q = &cars[j as usize];
                    prop_assert!((row[10 + 5 * k] - (q.x - cars[i].x) / 0.5).abs() < 1e-6);
                    prop_assert!((row[10 + 5 * k + 1] - (q.y - cars[i].y) / 0.5).abs() < 1e-6);
                    prop_assert_eq!(row[10 + 5 * k + 4], 1.0);
                }
                for k in nb.len()..8 {
                    prop_assert_eq!(&row[10 + 5 * k..15 + 5 * k], &[0.0; 5][..]);
                }
                for (k, (&a, &b)) in row[50..].iter().zip(lidar.iter()).enumerate() {
                    prop_assert_eq!(a, b, "car {} ray {}", i, k);
                }
            }
        }
    }

    #[test]
    fn car_inside_an_obstacle_is_flagged_and_blind() {
        let obstacles = vec![Obstacle::new([1.0, 1.0], [0.4, 0.4], 0.3)];
        let cars = vec![Car { x: 1.05, y: 0.95, theta: 0.0, v: 0.0 }, Car { x: 2.0, y: 2.0, theta: 0.0, v: 0.0 }];
        let s = Sensors::new(0.5, 0.05, 8, 32);
        let index = ObstacleIndex::build(&obstacles, s.radius);
        let mut grid = UniformGrid::new(Aabb2 { min: [0.0; 2], max: [3.0; 2] }, 0.5);
        grid.rebuild_points(cars.iter().map(|c| c.pos()));
        let goals = vec![[0.0; 2]; 2];
        let u_ref = vec![[0.0; 2]; 2];
        let scene = Scene {
            cars: &cars,
            goals: &goals,
            u_ref: &u_ref,
            obstacles: &obstacles,
            obstacle_index: &index,
            car_grid: &grid,
        };
        let mut obs = vec![0.0; 2 * 82];
        let mut coll = vec![false; 2];
        sense_all(&s, &scene, &mut obs, &mut coll);
        assert_eq!(coll, vec![true, false]);
        assert!(obs[50..82].iter().all(|&d| d == 0.0), "all rays see distance 0 from inside");
        assert!(obs[82 + 50..].iter().all(|&d| d == 1.0), "nothing in range of the second car");
    }

    #[test]
    fn two_touching_cars_collide_and_see_each_other() {
        let cars = vec![Car { x: 1.0, y: 1.0, theta: 0.0, v: 0.4 }, Car { x: 1.08, y: 1.0, theta: 0.0, v: 0.0 }];
        let s = Sensors::new(0.5, 0.05, 8, 32);
        let index = ObstacleIndex::build(&[], s.radius);
        let mut grid = UniformGrid::new(Aabb2 { min: [0.0; 2], max: [2.0; 2] }, 0.5);
        grid.rebuild_points(cars.iter().map(|c| c.pos()));
        let goals = vec![[0.0; 2]; 2];
        let u_ref = vec![[0.0; 2]; 2];
        let scene = Scene {
            cars: &cars,
            goals: &goals,
            u_ref: &u_ref,
            obstacles: &[],
            obstacle_index: &index,
            car_grid: &grid,
        };
        let mut row = vec![0.0; 82];
        assert!(sense_car(&s, &scene, 0, &mut row));
        assert!((row[10] - 0.16).abs() < 1e-5 && row[11] == 0.0);
        assert!((row[12] - (-0.4 / 1.6)).abs() < 1e-6, "relative velocity");
        assert_eq!(row[14], 1.0);
    }
}
