//! The command-line flags of the GCS link (`serve`, `sitl --realtime`), over the `[gcs]` table.

use std::net::SocketAddr;

use auvpilot_core::gcs::mission::GeoOrigin;
use auvpilot_core::gcs::modes::ModeNumbers;
use auvpilot_core::gcs::GcsConfig;

/// The command-line flags of the GCS link (`serve`, `sitl --realtime`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct GcsFlags {
    /// Serve ground stations that send first on this address (default 127.0.0.1:14560 when the
    /// GCS link is on). Giving it turns the GCS link on.
    #[arg(long, value_name = "ADDR")]
    pub gcs_listen: Option<SocketAddr>,
    /// Push heartbeat and telemetry to a ground station that listens (repeatable), e.g.
    /// 127.0.0.1:14550 (QGC) or 127.0.0.1:14540 (MAVSDK). Giving it turns the GCS link on.
    #[arg(long, value_name = "ADDR")]
    pub gcs_target: Vec<SocketAddr>,
    /// Where local NED (0, 0) is, for mission items in global frames: LAT,LON in degrees.
    #[arg(long, value_name = "LAT,LON", value_parser = parse_origin)]
    pub gcs_origin: Option<GeoOrigin>,
    /// MAVLink 2 signing on the GCS link with the key in FILE (64 hex digits on one line;
    /// `auvpilot keygen FILE` makes one): everything sent is signed, only frames signed with
    /// the key are accepted (RADIO_STATUS also unsigned). Turns the GCS link on.
    #[arg(long, value_name = "FILE")]
    pub signing_key_file: Option<std::path::PathBuf>,
    /// Write every GCS-link frame in and out to FILE as a .tlog (8-byte big-endian unix time
    /// in µs, then the frame). Turns the GCS link on.
    #[arg(long, value_name = "FILE")]
    pub tlog: Option<std::path::PathBuf>,
    /// With --tlog: log the vehicle link's frames too.
    #[arg(long, requires = "tlog")]
    pub tlog_vehicle_link: bool,
    /// How custom_mode numbers the modes: per_peer (default: PX4's layout for the ground
    /// stations whose system id is in `[gcs] px4_mode_system_ids`, MAVSDK's 245, ArduSub's for
    /// the others), or ardusub / px4 for every ground station. Turns the GCS link on.
    #[arg(long, value_name = "NUMBERS", value_parser = parse_mode_numbers)]
    pub gcs_mode_numbers: Option<ModeNumbers>,
}

fn parse_mode_numbers(text: &str) -> Result<ModeNumbers, String> {
    ModeNumbers::from_key(text).ok_or_else(|| {
        let known: Vec<_> = ModeNumbers::ALL.iter().map(|n| n.key()).collect();
        format!("{text:?}: expected one of {}", known.join(", "))
    })
}

fn parse_origin(text: &str) -> Result<GeoOrigin, String> {
    let (lat, lon) = text
        .split_once(',')
        .ok_or_else(|| format!("{text:?}: expected LAT,LON"))?;
    let parse = |v: &str| {
        v.trim()
            .parse::<f64>()
            .map_err(|e| format!("{text:?}: {v:?}: {e}"))
    };
    let origin = GeoOrigin {
        latitude_deg: parse(lat)?,
        longitude_deg: parse(lon)?,
    };
    origin.validate("--gcs-origin")?;
    Ok(origin)
}

impl GcsFlags {
    /// The GCS configuration: `base` (a `[gcs]` table) with the flags over it; `None` when
    /// neither turns the link on.
    pub fn apply(&self, base: Option<GcsConfig>) -> Option<GcsConfig> {
        let on = self.gcs_listen.is_some()
            || !self.gcs_target.is_empty()
            || self.gcs_origin.is_some()
            || self.signing_key_file.is_some()
            || self.tlog.is_some()
            || self.gcs_mode_numbers.is_some();
        let mut config = match (base, on) {
            (Some(config), _) => config,
            (None, true) => GcsConfig::default(),
            (None, false) => return None,
        };
        if let Some(listen) = self.gcs_listen {
            config.listen = listen;
        }
        for target in &self.gcs_target {
            if !config.targets.contains(target) {
                config.targets.push(*target);
            }
        }
        if let Some(origin) = self.gcs_origin {
            config.origin = Some(origin);
        }
        if let Some(key_file) = &self.signing_key_file {
            let mut settings = config.signing.take().unwrap_or_default();
            settings.key_file = key_file.clone();
            config.signing = Some(settings);
        }
        if let Some(tlog) = &self.tlog {
            config.tlog = Some(tlog.clone());
            config.tlog_vehicle_link |= self.tlog_vehicle_link;
        }
        if let Some(numbers) = self.gcs_mode_numbers {
            config.mode_numbers = numbers;
        }
        Some(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_numbers_flag_and_table_take_the_three_keys() {
        assert_eq!(parse_mode_numbers("per_peer"), Ok(ModeNumbers::PerPeer));
        assert_eq!(parse_mode_numbers("ardusub"), Ok(ModeNumbers::Ardusub));
        assert_eq!(parse_mode_numbers("px4"), Ok(ModeNumbers::Px4));
        assert_eq!(
            parse_mode_numbers("mavsdk"),
            Err("\"mavsdk\": expected one of per_peer, ardusub, px4".to_string())
        );
        let table: GcsConfig =
            toml::from_str("mode_numbers = \"px4\"\npx4_mode_system_ids = [245, 200]").unwrap();
        assert_eq!(table.mode_numbers, ModeNumbers::Px4);
        assert_eq!(table.px4_mode_system_ids, vec![245, 200]);
        let defaults: GcsConfig = toml::from_str("").unwrap();
        assert_eq!(defaults.mode_numbers, ModeNumbers::PerPeer);
        assert_eq!(defaults.px4_mode_system_ids, vec![245]);
        let error = toml::from_str::<GcsConfig>("mode_numbers = \"mavsdk\"").unwrap_err();
        assert!(error.to_string().contains("mode_numbers"), "{error}");
        let error = toml::from_str::<GcsConfig>("px4_mode_system_ids = [300]").unwrap_err();
        assert!(error.to_string().contains("px4_mode_system_ids"), "{error}");
        // The flag forces over the table.
        let flags = GcsFlags {
            gcs_mode_numbers: Some(ModeNumbers::Ardusub),
            ..GcsFlags::default()
        };
        let config = flags.apply(Some(table)).expect("the link is on");
        assert_eq!(config.mode_numbers, ModeNumbers::Ardusub);
    }
}
