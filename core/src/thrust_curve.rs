//! A thruster's thrust curve: what fraction of its full thrust a normalised motor output in
//! [-1, 1] gives (`[thrust_curve]` of a vehicle file). The vehicle link's commands are thrust
//! fractions (HIL_ACTUATOR_CONTROLS), so the bundled plant needs none; a link that commands
//! motor outputs (ArduSub's PWM) inverts the curve to ask for a thrust.
//!
//! - `linear`: thrust = output;
//! - `signed_square`: thrust = output |output|, none within `dead_band` of zero (ArduSub's
//!   SITL thrusters: +-25 us of 1500, `dead_band = 0.0625`; a T200's curve is convex too);
//! - `table`: `points = [[output, thrust], ...]`, increasing in both, through (0, 0), from -1
//!   to 1 (e.g. a T200's published curve at one voltage, normalised), interpolated linearly.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ThrustCurve {
    #[default]
    Linear,
    SignedSquare {
        dead_band: f64,
    },
    Table {
        points: Vec<[f64; 2]>,
    },
}

impl ThrustCurve {
    /// Checks the curve; the error names the field, the value and the rule.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            ThrustCurve::Linear => Ok(()),
            ThrustCurve::SignedSquare { dead_band } => {
                if (0.0..0.5).contains(dead_band) {
                    Ok(())
                } else {
                    Err(format!(
                        "thrust_curve.dead_band = {dead_band}: must be in [0, 0.5)"
                    ))
                }
            }
            ThrustCurve::Table { points } => validate_table(points),
        }
    }

    /// The thrust fraction of `output` (clamped to [-1, 1]).
    pub fn thrust(&self, output: f64) -> f64 {
        let output = output.clamp(-1.0, 1.0);
        match self {
            ThrustCurve::Linear => output,
            ThrustCurve::SignedSquare { dead_band } => {
                if output.abs() <= *dead_band {
                    0.0
                } else {
                    output * output.abs()
                }
            }
            ThrustCurve::Table { points } => interpolate(points, output, 0, 1),
        }
    }

    /// The output that gives the thrust fraction `thrust` (clamped to [-1, 1]): the inverse.
    /// With a dead band, a thrust below half the band's edge is zero and one above is given
    /// with at least the edge plus `resolution` (one step of the output's quantisation).
    pub fn output_for(&self, thrust: f64, resolution: f64) -> f64 {
        let thrust = thrust.clamp(-1.0, 1.0);
        match self {
            ThrustCurve::Linear => thrust,
            ThrustCurve::SignedSquare { dead_band } => {
                let edge = dead_band * dead_band;
                if thrust.abs() < edge / 2.0 {
                    return 0.0;
                }
                let magnitude = thrust.abs().sqrt().max(dead_band + resolution);
                thrust.signum() * magnitude.min(1.0)
            }
            ThrustCurve::Table { points } => interpolate(points, thrust, 1, 0),
        }
    }
}

fn validate_table(points: &[[f64; 2]]) -> Result<(), String> {
    let bad = |rule: &str| Err(format!("thrust_curve.points = {points:?}: {rule}"));
    if points.len() < 3 {
        return bad("needs at least 3 points");
    }
    let increasing = points
        .windows(2)
        .all(|pair| pair[1][0] > pair[0][0] && pair[1][1] > pair[0][1]);
    if !increasing {
        return bad("output and thrust must both increase");
    }
    let first = points[0];
    let last = points[points.len() - 1];
    if first != [-1.0, -1.0] && first[0] != -1.0 || last[0] != 1.0 {
        return bad("outputs must run from -1 to 1");
    }
    if interpolate(points, 0.0, 0, 1).abs() > 1e-9 {
        return bad("must pass through (0, 0)");
    }
    if first[1] < -1.0 || last[1] > 1.0 {
        return bad("thrusts must lie in [-1, 1]");
    }
    Ok(())
}

/// Piecewise-linear `to` of `value` on the `from` column of increasing points.
fn interpolate(points: &[[f64; 2]], value: f64, from: usize, to: usize) -> f64 {
    let value = value.clamp(points[0][from], points[points.len() - 1][from]);
    for pair in points.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        if value <= b[from] {
            let share = (value - a[from]) / (b[from] - a[from]);
            return a[to] + share * (b[to] - a[to]);
        }
    }
    points[points.len() - 1][to]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_curve_and_its_inverse() {
        let square = ThrustCurve::SignedSquare { dead_band: 0.0625 };
        assert_eq!(square.thrust(0.5), 0.25);
        assert_eq!(square.thrust(-0.5), -0.25);
        assert_eq!(square.thrust(0.06), 0.0);
        assert!((square.output_for(0.25, 0.0025) - 0.5).abs() < 1e-12);
        assert!((square.output_for(-0.09, 0.0025) + 0.3).abs() < 1e-12);
        // Below half the band edge's thrust: zero; above: at least past the band.
        assert_eq!(square.output_for(0.001, 0.0025), 0.0);
        assert_eq!(square.output_for(0.003, 0.0025), 0.065);
        let table = ThrustCurve::Table {
            points: vec![
                [-1.0, -0.75],
                [-0.5, -0.2],
                [0.0, 0.0],
                [0.5, 0.3],
                [1.0, 1.0],
            ],
        };
        table.validate().unwrap();
        assert!((table.thrust(0.25) - 0.15).abs() < 1e-12);
        assert!((table.output_for(0.65, 0.0) - 0.75).abs() < 1e-12);
        assert!((table.output_for(-0.2, 0.0) + 0.5).abs() < 1e-12);
        assert_eq!(ThrustCurve::Linear.output_for(0.3, 0.0), 0.3);
        let bad = ThrustCurve::Table {
            points: vec![[-1.0, -1.0], [0.2, 0.1], [1.0, 1.0]],
        };
        assert!(bad.validate().unwrap_err().contains("through (0, 0)"));
        assert!(ThrustCurve::SignedSquare { dead_band: 0.7 }
            .validate()
            .unwrap_err()
            .contains("thrust_curve.dead_band = 0.7"));
    }
}
