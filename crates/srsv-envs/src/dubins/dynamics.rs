//! Car kinematics (the GCBF+ simulation model) and forward Euler.

use serde::{Deserialize, Serialize};

use super::config::{U_MAX, V_MAX};

/// Heading-rate gain of the simulated car: `theta_dot = 20 * u_omega`.
///
/// GCBF+ simulates with 20 (its CBF-QP model says 10: we follow the simulation).
pub const OMEGA_GAIN: f32 = 20.0;

/// One car: position, heading, speed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Car {
    /// x position.
    pub x: f32,
    /// y position.
    pub y: f32,
    /// Heading (rad, never wrapped).
    pub theta: f32,
    /// Signed speed (reverse allowed), |v| <= 0.8.
    pub v: f32,
}

impl Car {
    /// Position as an array.
    #[inline]
    pub fn pos(&self) -> [f32; 2] {
        [self.x, self.y]
    }

    /// Velocity vector `(v cos theta, v sin theta)`.
    #[inline]
    pub fn velocity(&self) -> [f32; 2] {
        let (s, c) = self.theta.sin_cos();
        [self.v * c, self.v * s]
    }
}

/// Clips a control to the actuator limits.
#[inline]
pub fn clip_control(u: [f32; 2]) -> [f32; 2] {
    [u[0].clamp(-U_MAX, U_MAX), u[1].clamp(-U_MAX, U_MAX)]
}

/// One explicit Euler step of `x' = v cos, y' = v sin, theta' = 20 u_omega, v' = u_a` with the
/// (already clipped) control `u`, then the speed clip.
#[inline]
pub fn euler_step(car: &Car, u: [f32; 2], dt: f32) -> Car {
    let (s, c) = car.theta.sin_cos();
    Car {
        x: car.x + dt * car.v * c,
        y: car.y + dt * car.v * s,
        theta: car.theta + dt * OMEGA_GAIN * u[0],
        v: (car.v + dt * u[1]).clamp(-V_MAX, V_MAX),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_matches_hand_computation() {
        // theta = pi/2 so the car moves along +y; values computed by hand.
        let car = Car { x: 1.0, y: 2.0, theta: std::f32::consts::FRAC_PI_2, v: 0.5 };
        let n = euler_step(&car, [0.1, 2.0], 0.03);
        assert!((n.x - 1.0).abs() < 1e-6, "x {}", n.x);
        assert!((n.y - (2.0 + 0.03 * 0.5)).abs() < 1e-6, "y {}", n.y);
        assert!((n.theta - (std::f32::consts::FRAC_PI_2 + 0.03 * 20.0 * 0.1)).abs() < 1e-6);
        assert!((n.v - (0.5 + 0.03 * 2.0)).abs() < 1e-6);

        // Heading 0, a second step from the first one's state.
        let car = Car { x: 0.0, y: 0.0, theta: 0.0, v: 0.2 };
        let a = euler_step(&car, [0.5, -1.0], 0.1);
        assert!((a.x - 0.02).abs() < 1e-7 && a.y.abs() < 1e-7);
        assert!((a.theta - 1.0).abs() < 1e-6 && (a.v - 0.1).abs() < 1e-6);
        let b = euler_step(&a, [0.0, 0.0], 0.1);
        assert!((b.x - (0.02 + 0.1 * 0.1 * 1f32.cos())).abs() < 1e-6);
        assert!((b.y - 0.1 * 0.1 * 1f32.sin()).abs() < 1e-6);
    }

    #[test]
    fn speed_and_control_are_clipped() {
        let car = Car { v: 0.79, ..Car::default() };
        assert_eq!(euler_step(&car, [0.0, 3.0], 0.03).v, V_MAX);
        let car = Car { v: -0.79, ..Car::default() };
        assert_eq!(euler_step(&car, [0.0, -3.0], 0.03).v, -V_MAX);
        assert_eq!(clip_control([7.0, -9.0]), [3.0, -3.0]);
    }
}
