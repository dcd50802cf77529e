//! `auvpilot identify LOG... --vehicle BASE.toml --out VEHICLE.toml|DIR` and
//! `auvpilot identify --plan --vehicle BASE.toml [--out PLAN.toml]`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;

use auvpilot::identify::{self, output, plan};
use auvpilot_core::vehicle::VehicleSpec;

#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// Flight logs (.tlog): ArduSub's as a ground station records them, or this service's
    /// `--tlog --tlog-vehicle-link`.
    #[arg(required_unless_present = "plan")]
    pub logs: Vec<PathBuf>,
    /// The base vehicle file: geometry, thrusters and what the logs cannot tell.
    #[arg(long, value_name = "BASE.toml")]
    pub vehicle: PathBuf,
    /// The identified vehicle file (a path ending in .toml), or a directory for vehicle.toml,
    /// report.txt and the figures. With --plan: the plan file.
    #[arg(long, value_name = "VEHICLE.toml|DIR")]
    pub out: Option<PathBuf>,
    /// ArduSub's pilot gain (JS_GAIN_DEFAULT), over the log's own PilotGain.
    #[arg(long)]
    pub joystick_gain: Option<f64>,
    /// Split each log into blocks of this many seconds...
    #[arg(long, default_value_t = 20.0)]
    pub block_s: f64,
    /// ...and hold out every N-th for the prediction check.
    #[arg(long, default_value_t = 3)]
    pub holdout_every: usize,
    /// Print (or with --out write) an excitation plan instead.
    #[arg(long)]
    pub plan: bool,
    /// With --plan: the largest input, a fraction of full stick.
    #[arg(long, default_value_t = 0.7)]
    pub max_input: f64,
    /// With --plan: the radius (m) the vehicle must stay within.
    #[arg(long, default_value_t = 10.0)]
    pub area_m: f64,
}

pub fn run(args: IdentifyArgs) -> anyhow::Result<()> {
    let base = VehicleSpec::from_file(&args.vehicle)?;
    if args.plan {
        return write_plan(&args, &base);
    }
    if args.block_s.is_nan() || args.block_s < 5.0 || args.holdout_every < 2 {
        anyhow::bail!(
            "--block-s {} / --holdout-every {}: blocks of at least 5 s, every 2nd or later held out",
            args.block_s,
            args.holdout_every
        );
    }
    let options = identify::Options {
        block_s: args.block_s,
        holdout_every: args.holdout_every,
        joystick_gain: args.joystick_gain,
    };
    let flights = args
        .logs
        .iter()
        .map(|path| identify::log::read_flight(path, &base, options.joystick_gain))
        .collect::<Result<Vec<_>, _>>()?;
    let identification = identify::identify(&flights, &base, &options)?;
    let vehicle = output::identified_vehicle(&base, &identification);
    vehicle.validate().context("the identified vehicle")?;
    let now = auvpilot::campaign::parts::utc_text(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs()),
    );
    let file = output::vehicle_file_text(&vehicle, &identification, &base, &now)
        .map_err(anyhow::Error::msg)?;
    auvpilot::runtime::print_out(output::report_text(&identification, &base))?;
    if let Some(out) = &args.out {
        write_outputs(out, &file, &identification, &base)?;
    }
    Ok(())
}

fn write_outputs(
    out: &Path,
    file: &str,
    identification: &identify::Identification,
    base: &VehicleSpec,
) -> anyhow::Result<()> {
    if out.extension().is_some_and(|e| e == "toml") {
        std::fs::write(out, file).with_context(|| format!("writing {}", out.display()))?;
        auvpilot::runtime::say(format_args!("wrote {}", out.display()));
        return Ok(());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let vehicle_path = out.join("vehicle.toml");
    std::fs::write(&vehicle_path, file)
        .with_context(|| format!("writing {}", vehicle_path.display()))?;
    let report_path = out.join("report.txt");
    std::fs::write(&report_path, output::report_text(identification, base))
        .with_context(|| format!("writing {}", report_path.display()))?;
    let figures = output::write_figures(out, identification).map_err(anyhow::Error::msg)?;
    for path in [vehicle_path, report_path].iter().chain(&figures) {
        auvpilot::runtime::say(format_args!("wrote {}", path.display()));
    }
    Ok(())
}

fn write_plan(args: &IdentifyArgs, base: &VehicleSpec) -> anyhow::Result<()> {
    let limits = plan::PlanLimits {
        max_input: args.max_input,
        area_radius_m: args.area_m,
        joystick_gain: args.joystick_gain.unwrap_or(0.5),
    };
    let text = plan::plan(base, &limits)
        .and_then(|plan| plan.to_toml())
        .map_err(anyhow::Error::msg)?;
    match &args.out {
        Some(path) => {
            std::fs::write(path, &text).with_context(|| format!("writing {}", path.display()))?;
            auvpilot::runtime::say(format_args!("wrote {}", path.display()));
        }
        None => auvpilot::runtime::print_out(text)?,
    }
    Ok(())
}
