//! Thrust allocation: the wrench the controller asks for, split over the thrusters by the
//! pseudo-inverse of the configuration matrix, each thruster saturated at its own limits.
//! Commands travel normalised to [-1, 1], as in PX4's HIL_ACTUATOR_CONTROLS.

use nalgebra::{SMatrix, SVector, Vector3};

use serde::{Deserialize, Serialize};

/// Most actuator channels a vehicle may have (HIL_ACTUATOR_CONTROLS carries 16).
pub const MAX_THRUSTERS: usize = 8;

pub type ThrusterVector = SVector<f64, MAX_THRUSTERS>;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AllocationError {
    #[error("the thruster configuration cannot produce surge, sway and yaw independently (rank {0} < 3)")]
    RankDeficient(usize),
}

/// How the commanded wrench reaches the water.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ActuatorSpec {
    /// An ideal, fully actuated wrench actuator (the paper's assumption) with symmetric limits.
    Wrench {
        max_surge_force_n: f64,
        max_sway_force_n: f64,
        max_yaw_moment_nm: f64,
    },
    /// Horizontal thrusters at given positions and directions.
    Thrusters { thrusters: Vec<ThrusterSpec> },
}

/// One horizontal thruster, in the body frame (x forward, y starboard).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThrusterSpec {
    pub name: String,
    pub x_m: f64,
    pub y_m: f64,
    /// Direction of positive thrust, from the body x axis towards starboard.
    pub angle_deg: f64,
    pub max_forward_n: f64,
    pub max_reverse_n: f64,
}

/// Configuration matrix `B` (wrench = B f), its pseudo-inverse, and the thrust limits.
#[derive(Debug, Clone, PartialEq)]
pub struct Allocation {
    pub channels: usize,
    configuration: SMatrix<f64, 3, MAX_THRUSTERS>,
    pseudo_inverse: SMatrix<f64, MAX_THRUSTERS, 3>,
    max_forward_n: ThrusterVector,
    max_reverse_n: ThrusterVector,
}

/// What the allocation gives for one wrench request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AllocationResult {
    /// Normalised commands in [-1, 1]; only the first `channels` entries are used.
    pub commands: ThrusterVector,
    /// True when any thruster had to be clipped.
    pub saturated: bool,
}

impl Allocation {
    pub fn from_spec(spec: &ActuatorSpec) -> Result<Self, AllocationError> {
        let mut configuration = SMatrix::<f64, 3, MAX_THRUSTERS>::zeros();
        let mut max_forward_n = ThrusterVector::zeros();
        let mut max_reverse_n = ThrusterVector::zeros();
        let channels = match spec {
            ActuatorSpec::Wrench {
                max_surge_force_n,
                max_sway_force_n,
                max_yaw_moment_nm,
            } => {
                let limits = [max_surge_force_n, max_sway_force_n, max_yaw_moment_nm];
                for (axis, limit) in limits.iter().enumerate() {
                    configuration[(axis, axis)] = 1.0;
                    max_forward_n[axis] = **limit;
                    max_reverse_n[axis] = **limit;
                }
                3
            }
            ActuatorSpec::Thrusters { thrusters } => {
                for (index, thruster) in thrusters.iter().enumerate().take(MAX_THRUSTERS) {
                    let (sin, cos) = thruster.angle_deg.to_radians().sin_cos();
                    configuration[(0, index)] = cos;
                    configuration[(1, index)] = sin;
                    // Yaw moment of a force (fx, fy) applied at (x, y): x fy - y fx.
                    configuration[(2, index)] = thruster.x_m * sin - thruster.y_m * cos;
                    max_forward_n[index] = thruster.max_forward_n;
                    max_reverse_n[index] = thruster.max_reverse_n;
                }
                thrusters.len().min(MAX_THRUSTERS)
            }
        };
        let svd = configuration.svd(true, true);
        let rank = svd.rank(1e-9);
        if rank < 3 {
            return Err(AllocationError::RankDeficient(rank));
        }
        let pseudo_inverse = svd
            .pseudo_inverse(1e-9)
            .map_err(|_| AllocationError::RankDeficient(rank))?;
        Ok(Allocation {
            channels,
            configuration,
            pseudo_inverse,
            max_forward_n,
            max_reverse_n,
        })
    }

    /// Splits `wrench` over the thrusters and normalises each thrust by its limit.
    #[inline]
    pub fn allocate(&self, wrench: &Vector3<f64>) -> AllocationResult {
        // f = B^+ tau for every row at once (the rows past `channels` are zero): a fixed-size
        // product the compiler vectorises, rather than a strided row view and a dot per thruster.
        let thrusts_n = self.pseudo_inverse * wrench;
        let mut commands = ThrusterVector::zeros();
        let mut saturated = false;
        for index in 0..self.channels {
            let thrust_n = thrusts_n[index];
            let limit = if thrust_n >= 0.0 {
                self.max_forward_n[index]
            } else {
                self.max_reverse_n[index]
            };
            let command = thrust_n / limit;
            if command.abs() > 1.0 {
                saturated = true;
            }
            commands[index] = command.clamp(-1.0, 1.0);
        }
        AllocationResult {
            commands,
            saturated,
        }
    }

    /// The wrench that normalised commands produce (commands clipped to [-1, 1]; NaN counts as 0).
    #[inline]
    pub fn wrench_from_commands(&self, commands: &[f32]) -> Vector3<f64> {
        let mut wrench = Vector3::zeros();
        // Zipped iterators rather than indexing: no bounds checks in the loop.
        let limits = self.max_forward_n.iter().zip(self.max_reverse_n.iter());
        let channels = commands
            .iter()
            .zip(limits)
            .zip(self.configuration.column_iter());
        for ((command, (max_forward_n, max_reverse_n)), column) in channels.take(self.channels) {
            let command = if command.is_finite() {
                f64::from(*command).clamp(-1.0, 1.0)
            } else {
                0.0
            };
            let limit = if command >= 0.0 {
                max_forward_n
            } else {
                max_reverse_n
            };
            wrench += column * (command * limit);
        }
        wrench
    }

    /// The largest surge force, sway force and yaw moment each available on its own.
    pub fn axis_limits(&self) -> Vector3<f64> {
        let mut limits = Vector3::zeros();
        for axis in 0..3 {
            for index in 0..self.channels {
                let gain = self.configuration[(axis, index)].abs();
                limits[axis] += gain * self.max_forward_n[index].min(self.max_reverse_n[index]);
            }
        }
        limits
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ideal_wrench_actuator_round_trips_within_limits() {
        let allocation = Allocation::from_spec(&ActuatorSpec::Wrench {
            max_surge_force_n: 1000.0,
            max_sway_force_n: 2000.0,
            max_yaw_moment_nm: 500.0,
        })
        .unwrap();
        let wrench = Vector3::new(120.0, -900.0, 40.0);
        let result = allocation.allocate(&wrench);
        assert!(!result.saturated);
        let commands: Vec<f32> = result.commands.iter().map(|c| *c as f32).collect();
        let back = allocation.wrench_from_commands(&commands);
        assert!((back - wrench).norm() < 1e-3, "{back}");
        let over = allocation.allocate(&Vector3::new(5000.0, 0.0, 0.0));
        assert!(over.saturated);
        assert_eq!(over.commands[0], 1.0);
    }
}
