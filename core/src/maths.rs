//! The maths the autopilot and the plant share: the planar rotation `J(psi)` of eq. (2), cheap
//! exact `(sin, cos)` of slowly moving angles, angle wrapping, and the body-frame wrench type.

use nalgebra::Matrix3;

/// The rotation `J(psi)` of eq. (2), body to NED on the horizontal plane.
#[inline]
pub fn rotation(yaw_rad: f64) -> Matrix3<f64> {
    let (sin, cos) = yaw_rad.sin_cos();
    rotation_from(sin, cos)
}

/// `(sin, cos)` of `angle_rad`, from those of a nearby `base_rad`: within a millirad the
/// angle-addition formulas with a fifth-order series of the increment are exact to double
/// precision and several times cheaper than `sin_cos` (RK4 stage headings, disturbance phases).
#[inline]
pub fn sin_cos_near(angle_rad: f64, base_rad: f64, base: (f64, f64)) -> (f64, f64) {
    let delta = angle_rad - base_rad;
    if delta.abs() > 1e-3 {
        return angle_rad.sin_cos();
    }
    let d2 = delta * delta;
    // Multiplications by the reciprocal factorials rather than five divisions per call: the
    // series terms are below 1e-6 of the result, so the rounding of 1/6, 1/20, ... could move
    // the result only if it sat within 1e-7 of an ulp of a rounding boundary (the scenario runs
    // come out bit-identical).
    let sin_delta = delta * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0)));
    let cos_delta = 1.0 - d2 * 0.5 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0)));
    let (sin, cos) = base;
    (
        sin * cos_delta + cos * sin_delta,
        cos * cos_delta - sin * sin_delta,
    )
}

/// `(sin, cos)` of an angle that moves a little from call to call (a heading or a path phase
/// sampled at 1 kHz): `sin_cos_near` from the point of a grid of 1/1024 rad next to it towards
/// zero, whose exact `sin_cos` is remembered until the angle leaves that cell. Accurate to an
/// ulp or two like `sin_cos_near`; the value is a function of the angle alone, never of the call
/// history (unlike chaining from the previous value), so two users that see the same angles get
/// the same bits. A 0.01 rad/s turn at 1 kHz costs one `sin_cos` per ~100 calls.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinCosGrid {
    /// `trunc(angle * 1024)` of the cell whose `sin_cos` is remembered, its angle, its `sin_cos`.
    cell: i64,
    cell_rad: f64,
    cell_sin_cos: (f64, f64),
}

impl SinCosGrid {
    /// Cells per radian: a power of two, so that a cell's angle is exact.
    const CELLS_PER_RAD: f64 = 1024.0;

    pub fn new() -> Self {
        SinCosGrid {
            cell: 0,
            cell_rad: 0.0,
            cell_sin_cos: (0.0, 1.0),
        }
    }

    #[inline]
    pub fn sin_cos(&mut self, angle_rad: f64) -> (f64, f64) {
        // `as` truncates (towards zero) and saturates, so |angle - cell angle| < 1/1024 rad,
        // inside `sin_cos_near`'s millirad; NaN lands in cell 0 and stays NaN.
        // The remembered cell angle rather than one recomputed from `cell`: while the angle stays
        // in its cell (the predicted branch) the series need not wait for the conversions.
        let cell = (angle_rad * Self::CELLS_PER_RAD) as i64;
        if cell != self.cell {
            self.cell = cell;
            self.cell_rad = cell as f64 / Self::CELLS_PER_RAD;
            self.cell_sin_cos = self.cell_rad.sin_cos();
        }
        sin_cos_near(angle_rad, self.cell_rad, self.cell_sin_cos)
    }
}

impl Default for SinCosGrid {
    fn default() -> Self {
        Self::new()
    }
}

/// `J(psi)` from `(sin psi, cos psi)`.
#[inline]
pub fn rotation_from(sin: f64, cos: f64) -> Matrix3<f64> {
    Matrix3::new(cos, -sin, 0.0, sin, cos, 0.0, 0.0, 0.0, 1.0)
}

/// A body-frame wrench `[surge force N, sway force N, yaw moment N m]`.
pub type Wrench = nalgebra::Vector3<f64>;

/// Wraps an angle to (-pi, pi].
#[inline]
pub fn wrap_angle_rad(angle_rad: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    // `%` is a call to a software fmod (about 100 instructions). Headings and heading errors
    // are nearly always within two turns, where it has a cheaper exact form: the identity below
    // 2 pi, and one subtraction of 2 pi below 4 pi (exact there, by Sterbenz's lemma).
    let magnitude = angle_rad.abs();
    let mut wrapped = if magnitude < two_pi {
        angle_rad
    } else if magnitude < 2.0 * two_pi {
        angle_rad - two_pi.copysign(angle_rad)
    } else {
        angle_rad % two_pi
    };
    if wrapped <= -std::f64::consts::PI {
        wrapped += two_pi;
    } else if wrapped > std::f64::consts::PI {
        wrapped -= two_pi;
    }
    wrapped
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_cos_grid_matches_sin_cos_and_forgets_its_history() {
        let mut kept = SinCosGrid::new();
        // A heading turning at 0.073 rad/s sampled at 1 kHz, over more than two turns each way.
        for n in 0..400_000 {
            let angle = -14.6 + n as f64 * 7.3e-5;
            let (sin, cos) = kept.sin_cos(angle);
            let (exact_sin, exact_cos) = angle.sin_cos();
            assert!((sin - exact_sin).abs() <= 4e-16, "sin at {angle}");
            assert!((cos - exact_cos).abs() <= 4e-16, "cos at {angle}");
            // The value depends on the angle only, not on what the grid saw before.
            assert_eq!((sin, cos), SinCosGrid::new().sin_cos(angle), "at {angle}");
        }
        for angle in [1e300, -1e17, f64::INFINITY, f64::NAN] {
            let (sin, cos) = kept.sin_cos(angle);
            let (exact_sin, exact_cos) = angle.sin_cos();
            assert!(sin.to_bits() == exact_sin.to_bits() || (sin.is_nan() && exact_sin.is_nan()));
            assert!(cos.to_bits() == exact_cos.to_bits() || (cos.is_nan() && exact_cos.is_nan()));
        }
    }
}
