//! The plant's clock (`time_boot_ms`) mapped onto the service's monotonic clock:
//! `service = offset + plant * scale`, where `scale` is service seconds per plant second (1 for a
//! real vehicle, `1 / speedup` for a SITL run faster than real time).
//!
//! Each message gives a pair (plant stamp, arrival on the service's clock). The arrival is the
//! mapped stamp plus a latency that is never negative, so:
//! - `scale` is the least-squares slope over a window of recent pairs (jitter averages out);
//! - `offset` follows the lower envelope of `arrival - stamp * scale` over the newest pairs (the
//!   least-delayed messages), so jittery late messages do not drag it, and a shift of the
//!   plant's clock is followed within a few messages.
//!
//! A stamp that goes forwards by more than `max_jump_s` (a reset clock), or backwards by more
//! than [`RESTART_BACKWARDS_S`] (a reboot, however early in the run: the plant's clock never
//! goes back, while the stamps of two streams may cross by a few milliseconds), starts the
//! mapping afresh; a stream that stops leaves the mapping as it was.

use std::collections::VecDeque;

/// Pairs kept for the fit.
const WINDOW: usize = 64;
/// The newest pairs the offset's lower envelope is taken over: short, so that a shift of the
/// plant's clock (a stalled SITL re-basing its clock) is followed within about a second.
const OFFSET_WINDOW: usize = 16;
/// Plant seconds spanned before the slope is trusted (before: `nominal_scale`).
const MIN_SPAN_S: f64 = 2.0;
/// A stamp this much older than the newest is a restart of the plant's clock (a few seconds
/// into a run, a reboot goes back less than `max_jump_s`; mixed into the fit, the pairs of two
/// time bases gave a mapping seconds off).
pub const RESTART_BACKWARDS_S: f64 = 0.5;

#[derive(Debug, Clone)]
pub struct TimeMap {
    pairs: VecDeque<(f64, f64)>,
    nominal_scale: f64,
    max_jump_s: f64,
    scale: f64,
    offset: Option<f64>,
    resets: u64,
}

impl TimeMap {
    /// `nominal_scale`: service seconds per plant second assumed until measured.
    pub fn new(nominal_scale: f64, max_jump_s: f64) -> Self {
        TimeMap {
            pairs: VecDeque::with_capacity(WINDOW + 1),
            nominal_scale,
            max_jump_s,
            scale: nominal_scale,
            offset: None,
            resets: 0,
        }
    }

    pub fn scale(&self) -> f64 {
        self.scale
    }

    pub fn offset(&self) -> Option<f64> {
        self.offset
    }

    /// Times the mapping started afresh after a jump of the plant's clock.
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// A message stamped `plant_s` arrived at `service_s`. Returns `false` when the stamp
    /// jumped and the mapping started again from it.
    pub fn observe(&mut self, plant_s: f64, service_s: f64) -> bool {
        if !(plant_s.is_finite() && service_s.is_finite()) {
            return true;
        }
        let mut continuous = true;
        if let Some(&(last_plant, _)) = self.pairs.back() {
            let step_s = plant_s - last_plant;
            if step_s > self.max_jump_s || -step_s > RESTART_BACKWARDS_S.min(self.max_jump_s) {
                self.pairs.clear();
                self.scale = self.nominal_scale;
                self.offset = None;
                self.resets += 1;
                continuous = false;
            }
        }
        self.pairs.push_back((plant_s, service_s));
        if self.pairs.len() > WINDOW {
            self.pairs.pop_front();
        }
        self.fit();
        continuous
    }

    fn fit(&mut self) {
        let n = self.pairs.len() as f64;
        let (first, last) = match (self.pairs.front(), self.pairs.back()) {
            (Some(first), Some(last)) => (first.0.min(last.0), first.0.max(last.0)),
            _ => return,
        };
        let span = self
            .pairs
            .iter()
            .fold((first, last), |(lo, hi), (t, _)| (lo.min(*t), hi.max(*t)));
        if span.1 - span.0 >= MIN_SPAN_S {
            let mean_t = self.pairs.iter().map(|p| p.0).sum::<f64>() / n;
            let mean_s = self.pairs.iter().map(|p| p.1).sum::<f64>() / n;
            let (mut stt, mut sts) = (0.0, 0.0);
            for (t, s) in &self.pairs {
                stt += (t - mean_t) * (t - mean_t);
                sts += (t - mean_t) * (s - mean_s);
            }
            let slope = sts / stt;
            if slope.is_finite() && slope > 0.0 {
                self.scale = slope;
            }
        }
        let scale = self.scale;
        self.offset = self
            .pairs
            .iter()
            .rev()
            .take(OFFSET_WINDOW)
            .map(|(t, s)| s - t * scale)
            .reduce(f64::min);
    }

    /// The service time of plant time `plant_s` (as the least-delayed messages arrive).
    pub fn to_service(&self, plant_s: f64) -> Option<f64> {
        self.offset.map(|offset| offset + plant_s * self.scale)
    }

    /// The plant time at service time `service_s`.
    pub fn to_plant(&self, service_s: f64) -> Option<f64> {
        self.offset.map(|offset| (service_s - offset) / self.scale)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_offset_and_rate_through_jitter_and_restarts_on_a_reboot() {
        let mut map = TimeMap::new(1.0, 10.0);
        // A plant 10x faster than real time, 0.05 s latency plus up to 0.03 s of jitter.
        let mut seed = 12345u64;
        for n in 0..400 {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            let jitter = (seed >> 33) as f64 / (1u64 << 31) as f64 * 0.03;
            let plant = n as f64 * 0.1;
            map.observe(plant, 100.0 + plant / 10.0 + 0.05 + jitter);
        }
        assert!((map.scale() - 0.1).abs() < 2e-3, "{}", map.scale());
        let at = map.to_service(40.0).unwrap();
        assert!((at - (100.0 + 4.0 + 0.05)).abs() < 0.02, "{at}");
        let back = map.to_plant(at).unwrap();
        assert!((back - 40.0).abs() < 1e-9);
        // The plant reboots: its clock is back at zero.
        assert!(!map.observe(0.0, 200.0));
        assert_eq!(map.resets(), 1);
        assert!((map.to_service(1.0).unwrap() - 201.0).abs() < 1e-9);
    }

    /// A plant that restarts a few seconds into a run (its clock back at zero, a jump shorter
    /// than `max_jump_s`) and then runs on: the mapping is on the new time base within a
    /// second of the plant's messages, at 10 Hz.
    #[test]
    fn a_restart_early_in_a_run_re_locks_on_the_new_time_base() {
        let mut map = TimeMap::new(1.0, 10.0);
        for n in 0..50 {
            let plant = n as f64 * 0.1;
            map.observe(plant, 100.0 + plant + 0.02);
        }
        // 5 s in, the plant restarts 1 s later (service time 106.0) from zero.
        for n in 0..10 {
            let plant = n as f64 * 0.1;
            map.observe(plant, 106.0 + plant + 0.02);
        }
        let at = map.to_service(1.0).unwrap();
        assert!(
            (at - 107.02).abs() < 0.01,
            "plant 1.0 s maps to {at}, not 107.02"
        );
        assert!((map.scale() - 1.0).abs() < 1e-6, "{}", map.scale());
    }

    /// The soak of the mapping: a simulated day of a real vehicle's stream (25 Hz, the stamps
    /// in whole milliseconds as `time_boot_ms` carries them, the vehicle's crystal 50 ppm fast
    /// or slow, 2 to 30 ms of latency) into a service whose clock started an hour earlier. Over
    /// all 2.16 million messages the mapping never starts afresh, a mapped stamp is never
    /// further from the true send time than the largest latency, and the mean error of the last
    /// hour is the first hour's (no drift).
    #[test]
    fn a_day_of_a_25_hz_stream_maps_without_drift_or_a_reset() {
        for skew in [1.0 + 50e-6, 1.0 - 50e-6] {
            let (map, worst_s, hourly_mean_s) = a_day_of_stamps(skew);
            assert_eq!(map.resets(), 0);
            // The slope of a 2.5 s window through 28 ms of jitter is good to a few tenths of a
            // percent: tens of microseconds over the 40 ms the mapping extrapolates.
            assert!((map.scale() - 1.0 / skew).abs() < 5e-3, "{}", map.scale());
            assert!(worst_s < 0.030, "skew {skew}: worst {worst_s} s");
            let (first, last) = (hourly_mean_s[0], hourly_mean_s[23]);
            assert!(
                (0.0..0.010).contains(&first),
                "skew {skew}: {hourly_mean_s:?}"
            );
            assert!(
                (last - first).abs() < 0.0005,
                "skew {skew}: drift: {hourly_mean_s:?}"
            );
        }
    }

    /// The map after a day at `skew` plant seconds per true second, the worst |error| after
    /// the first minute, and the mean error of each hour.
    fn a_day_of_stamps(skew: f64) -> (TimeMap, f64, Vec<f64>) {
        const PER_HOUR: usize = 25 * 3600;
        let mut map = TimeMap::new(1.0, 10.0);
        let mut seed = 2024u64;
        let (mut worst_s, mut hour_sum_s) = (0.0f64, 0.0);
        let mut hourly_mean_s = Vec::new();
        for n in 0..24 * PER_HOUR {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            let latency_s = 0.002 + (seed >> 33) as f64 / (1u64 << 31) as f64 * 0.028;
            let sent_s = 3600.0 + n as f64 * 0.04;
            let plant_s = ((sent_s - 3600.0) * skew * 1000.0).floor() / 1000.0;
            assert!(
                map.observe(plant_s, sent_s + latency_s),
                "reset at message {n}"
            );
            let error_s = map.to_service(plant_s).unwrap() - sent_s;
            if n >= 25 * 60 {
                worst_s = worst_s.max(error_s.abs()); // after the first minute's fill
            }
            hour_sum_s += error_s;
            if (n + 1) % PER_HOUR == 0 {
                hourly_mean_s.push(hour_sum_s / PER_HOUR as f64);
                hour_sum_s = 0.0;
            }
        }
        (map, worst_s, hourly_mean_s)
    }
}
