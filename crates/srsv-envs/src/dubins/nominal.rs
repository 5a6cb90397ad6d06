//! The GCBF+ nominal controller `u_ref`.

use super::dynamics::Car;

/// Heading gain k_omega.
pub const K_OMEGA: f32 = 1.0;
/// Position gain k_v.
pub const K_V: f32 = 2.3;
/// Speed damping k_a.
pub const K_A: f32 = 2.5;

/// Wraps an angle to (-pi, pi].
#[inline]
pub fn wrap_angle(a: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI { w + TAU } else { w }
}

/// `u_ref = [k_omega * wrap(bearing - theta), -k_a v + k_v min(d, R)]`, before the actuator clip.
///
/// The turn command is clipped to +-5 as in GCBF+ (inactive since |wrap| <= pi); the env's
/// +-3 actuator clip then applies to the sum with the policy's residual.
#[inline]
pub fn u_ref(car: &Car, goal: [f32; 2], sense_radius: f32) -> [f32; 2] {
    let dx = goal[0] - car.x;
    let dy = goal[1] - car.y;
    let d = (dx * dx + dy * dy).sqrt();
    let bearing = dy.atan2(dx);
    let omega = (K_OMEGA * wrap_angle(bearing - car.theta)).clamp(-5.0, 5.0);
    let accel = -K_A * car.v + K_V * d.min(sense_radius);
    [omega, accel]
}

#[cfg(test)]
mod tests {
    use super::super::dynamics::{clip_control, euler_step};
    use super::*;

    #[test]
    fn wrap_is_in_range() {
        use std::f32::consts::PI;
        for k in -20..20 {
            let a = k as f32 * 0.7;
            let w = wrap_angle(a);
            assert!(w > -PI - 1e-6 && w <= PI + 1e-6, "{a} -> {w}");
            assert!((w.cos() - a.cos()).abs() < 1e-4 && (w.sin() - a.sin()).abs() < 1e-4, "{a} -> {w}");
        }
    }

    #[test]
    fn u_ref_drives_a_lone_car_to_its_goal() {
        // Goal behind and to the side of the car: it has to turn around.
        for (goal, theta) in [([1.5, 0.8], std::f32::consts::PI), ([-1.0, -1.2], 0.3), ([0.0, 2.0], -1.0)] {
            let mut car = Car { x: 0.0, y: 0.0, theta, v: 0.0 };
            let mut reached_at = None;
            for t in 0..400 {
                let u = clip_control(u_ref(&car, goal, 0.5));
                car = euler_step(&car, u, 0.03);
                let d = ((goal[0] - car.x).powi(2) + (goal[1] - car.y).powi(2)).sqrt();
                if d < 0.1 {
                    reached_at = Some(t);
                    break;
                }
            }
            let t = reached_at.unwrap_or_else(|| panic!("u_ref did not reach {goal:?} from theta {theta}"));
            // About 73 steps per metre plus a start-up (GCBF+ note): well inside one episode.
            assert!(t < 256, "took {t} steps");
        }
    }
}
