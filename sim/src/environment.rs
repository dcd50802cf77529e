//! The environment: the paper's windowed sinusoidal disturbance (56), ocean currents (constant
//! plus a first-order Gauss-Markov variation) and measurement noise. Every random process draws
//! from one seeded generator, so a run is deterministic.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use auvpilot_core::maths::SinCosGrid;
use auvpilot_core::validation;

/// Environment as written in a scenario's `[environment]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvironmentConfig {
    /// Seed of every random process of the run.
    pub seed: u64,
    pub disturbance: DisturbanceConfig,
    pub current: CurrentConfig,
    pub noise: NoiseConfig,
}

/// The paper's body-frame disturbance, eq. (56): `amplitude sin(omega t)` inside a time window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DisturbanceConfig {
    /// `[surge N, sway N, yaw N m]`.
    pub amplitude: [f64; 3],
    pub frequency_rad_s: f64,
    pub start_s: f64,
    pub end_s: f64,
}

/// Ocean current in NED: a constant part plus a slowly varying Gauss-Markov part on its speed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CurrentConfig {
    pub speed_m_s: f64,
    /// Direction the water flows towards, clockwise from north.
    pub direction_deg: f64,
    /// Stationary standard deviation of the speed variation (0 = constant current).
    pub variation_sigma_m_s: f64,
    pub variation_time_constant_s: f64,
}

/// Gaussian noise on what the sensors report (standard deviations), and sample loss.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    pub position_m: f64,
    pub heading_rad: f64,
    pub velocity_m_s: f64,
    pub yaw_rate_rad_s: f64,
    /// Probability that a state sample is lost on its way to the controller.
    pub sample_loss_rate: f64,
}

impl Default for EnvironmentConfig {
    fn default() -> Self {
        EnvironmentConfig {
            seed: 1,
            disturbance: DisturbanceConfig::default(),
            current: CurrentConfig::default(),
            noise: NoiseConfig::default(),
        }
    }
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        DisturbanceConfig {
            amplitude: [0.0; 3],
            frequency_rad_s: 0.13,
            start_s: 200.0,
            end_s: 400.0,
        }
    }
}

impl Default for CurrentConfig {
    fn default() -> Self {
        CurrentConfig {
            speed_m_s: 0.0,
            direction_deg: 0.0,
            variation_sigma_m_s: 0.0,
            variation_time_constant_s: 300.0,
        }
    }
}

impl Default for NoiseConfig {
    fn default() -> Self {
        NoiseConfig {
            position_m: 0.0,
            heading_rad: 0.0,
            velocity_m_s: 0.0,
            yaw_rate_rad_s: 0.0,
            sample_loss_rate: 0.0,
        }
    }
}

impl EnvironmentConfig {
    /// Checks every value; the message names the key and the value.
    pub fn validate(&self) -> Result<(), String> {
        let finite = |key: &str, value: f64| {
            validation::finite(&format!("environment.{key}"), value).map(|_| ())
        };
        let non_negative = |key: &str, value: f64| {
            validation::non_negative(&format!("environment.{key}"), value).map(|_| ())
        };
        for (axis, value) in self.disturbance.amplitude.iter().enumerate() {
            finite(&format!("disturbance.amplitude[{axis}]"), *value)?;
        }
        finite(
            "disturbance.frequency_rad_s",
            self.disturbance.frequency_rad_s,
        )?;
        finite("disturbance.start_s", self.disturbance.start_s)?;
        finite("disturbance.end_s", self.disturbance.end_s)?;
        non_negative("current.speed_m_s", self.current.speed_m_s)?;
        finite("current.direction_deg", self.current.direction_deg)?;
        non_negative(
            "current.variation_sigma_m_s",
            self.current.variation_sigma_m_s,
        )?;
        if self.current.variation_time_constant_s.partial_cmp(&0.0)
            != Some(std::cmp::Ordering::Greater)
        {
            return Err(format!(
                "environment.current.variation_time_constant_s = {}: must be > 0",
                self.current.variation_time_constant_s
            ));
        }
        non_negative("noise.position_m", self.noise.position_m)?;
        non_negative("noise.heading_rad", self.noise.heading_rad)?;
        non_negative("noise.velocity_m_s", self.noise.velocity_m_s)?;
        non_negative("noise.yaw_rate_rad_s", self.noise.yaw_rate_rad_s)?;
        let loss = self.noise.sample_loss_rate;
        if !(0.0..1.0).contains(&loss) {
            return Err(format!(
                "environment.noise.sample_loss_rate = {loss}: must be in [0, 1)"
            ));
        }
        Ok(())
    }
}

/// The environment's state during a run.
#[derive(Debug, Clone)]
pub struct Environment {
    config: EnvironmentConfig,
    rng: ChaCha8Rng,
    current_variation_m_s: f64,
    /// `(sin, cos)` of the current's direction.
    current_direction: (f64, f64),
    /// No sensor noise configured: `measure` then skips its six draws (they would all be 0).
    noise_free: bool,
}

impl Environment {
    pub fn new(config: EnvironmentConfig) -> Self {
        let rng = ChaCha8Rng::seed_from_u64(config.seed);
        let current_direction = config.current.direction_deg.to_radians().sin_cos();
        let n = &config.noise;
        // `gaussian` draws only for `sigma > 0`.
        let noisy = [
            n.position_m,
            n.heading_rad,
            n.velocity_m_s,
            n.yaw_rate_rad_s,
        ]
        .iter()
        .any(|sigma| *sigma > 0.0);
        Environment {
            config,
            rng,
            current_variation_m_s: 0.0,
            current_direction,
            noise_free: !noisy,
        }
    }

    pub fn config(&self) -> &EnvironmentConfig {
        &self.config
    }

    /// Whether every sensor-noise deviation is zero (then `gaussian` would draw nothing).
    #[inline]
    pub fn is_noise_free(&self) -> bool {
        self.noise_free
    }

    /// The disturbance force of eq. (56) at `time_s`, in the body frame.
    pub fn disturbance_force(&self, time_s: f64) -> Vector3<f64> {
        let d = &self.config.disturbance;
        if time_s < d.start_s || time_s > d.end_s {
            return Vector3::zeros();
        }
        let wave = (d.frequency_rad_s * time_s).sin();
        Vector3::new(d.amplitude[0], d.amplitude[1], d.amplitude[2]) * wave
    }

    /// Current `[north, east]` m/s, held over one step.
    #[inline]
    pub fn current_ned(&self) -> [f64; 2] {
        let speed = self.config.current.speed_m_s + self.current_variation_m_s;
        let (sin, cos) = self.current_direction;
        [speed * cos, speed * sin]
    }

    /// The disturbance at the three RK4 stage times `t`, `t + dt/2`, `t + dt`, each phase's
    /// `sin` from a fresh `SinCosGrid` (the values `disturbance_at_stages_with` gives).
    pub fn disturbance_at_stages(&self, time_s: f64, dt_s: f64) -> [Vector3<f64>; 3] {
        self.disturbance_at_stages_with(time_s, dt_s, &mut SinCosGrid::new())
    }

    /// As `disturbance_at_stages`, with a grid kept by the caller from step to step: the phase
    /// moves by `omega dt` (1.3e-4 rad in the paper) per step, so a `sin_cos` is needed only
    /// every few steps instead of every step (one per step would be most of a plant step's
    /// time inside the disturbance window).
    #[inline]
    pub fn disturbance_at_stages_with(
        &self,
        time_s: f64,
        dt_s: f64,
        phase_sin_cos: &mut SinCosGrid,
    ) -> [Vector3<f64>; 3] {
        let d = &self.config.disturbance;
        let times = [time_s, time_s + 0.5 * dt_s, time_s + dt_s];
        if times[2] < d.start_s || times[0] > d.end_s {
            return [Vector3::zeros(); 3];
        }
        let amplitude = Vector3::new(d.amplitude[0], d.amplitude[1], d.amplitude[2]);
        let mut at = |t: f64| {
            if t < d.start_s || t > d.end_s {
                return Vector3::zeros();
            }
            // eq. (56)
            amplitude * phase_sin_cos.sin_cos(d.frequency_rad_s * t).0
        };
        // Three calls rather than `times.map(at)`, which the compiler left as a call per stage.
        [at(times[0]), at(times[1]), at(times[2])]
    }

    /// Advances the slowly varying processes by one step (exact discretisation of the
    /// first-order Gauss-Markov process).
    #[inline]
    pub fn advance(&mut self, dt_s: f64) {
        let c = &self.config.current;
        if c.variation_sigma_m_s > 0.0 {
            let decay = (-dt_s / c.variation_time_constant_s).exp();
            let drive = c.variation_sigma_m_s * (1.0 - decay * decay).sqrt();
            let sample: f64 = StandardNormal.sample(&mut self.rng);
            self.current_variation_m_s = decay * self.current_variation_m_s + drive * sample;
        }
    }

    /// One zero-mean Gaussian draw with the given deviation (0 draws nothing, so noise-free runs
    /// do not consume random numbers).
    pub fn gaussian(&mut self, sigma: f64) -> f64 {
        if sigma > 0.0 {
            let sample: f64 = StandardNormal.sample(&mut self.rng);
            sigma * sample
        } else {
            0.0
        }
    }

    /// Whether the next state sample is lost.
    #[inline]
    pub fn sample_lost(&mut self) -> bool {
        let rate = self.config.noise.sample_loss_rate;
        rate > 0.0 && rand::Rng::gen::<f64>(&mut self.rng) < rate
    }
}
