//! The GCS link's edge in the service: its socket, the [`VehicleControl`] adapter over the
//! [`VehicleSide`], and the mission runner (which item of the stored mission is being flown).
//!
//! It runs in the service's task as branches of the same `select!` as the vehicle link. The
//! control path never encodes telemetry: the GCS branch reads the vehicle side's latest state
//! and step when its own timer fires, and encodes there.

use std::net::SocketAddr;
use std::sync::Arc;

use nalgebra::Vector3;
use tokio::net::UdpSocket;

use crate::clock::MonoTime;
use crate::gcs::modes::FlightMode;
use crate::gcs::params::{FailsafeSettings, Tunables};
use crate::gcs::telemetry::{MissionProgress, VehicleSnapshot};
use crate::gcs::{Datagrams, Gcs, GcsConfig, Refusal, VehicleControl};
use crate::guidance::{GuidanceConfig, MissionItem, Trajectory};
use crate::service::vehicle_side::{Mode, VehicleEvent, VehicleSide};
use auvpilot_dialect::auvpilot::MavSeverity;

/// Which mission the vehicle flies and where it is in it.
#[derive(Debug, Clone)]
pub struct MissionRunner {
    items: Arc<[MissionItem]>,
    guidance: GuidanceConfig,
    progress: MissionProgress,
    /// State time the current run started at (steps before it belong to something else).
    run_start_usec: u64,
}

impl MissionRunner {
    pub fn new(guidance: GuidanceConfig) -> Self {
        MissionRunner {
            items: Arc::from(Vec::new()),
            guidance,
            progress: MissionProgress::default(),
            run_start_usec: 0,
        }
    }

    /// Flies the stored mission from item `seq`: from the vehicle's current pose, transit onto
    /// the item, then the items; the trajectory holds the last pose at the end.
    fn start(&mut self, side: &mut VehicleSide, seq: u16) -> Result<(), Refusal> {
        let from = usize::from(seq);
        if from >= self.items.len() {
            return Err(Refusal::denied(format!(
                "mission start refused: item {seq} of {} does not exist",
                self.items.len()
            )));
        }
        let Some(state) = side.latest_state().copied() else {
            return Err(Refusal::temporarily_rejected(
                "mission start refused: no vehicle state yet",
            ));
        };
        let pose = Vector3::new(state.north_m, state.east_m, state.yaw_rad);
        let trajectory = Trajectory::build(
            &self.items[from..],
            &self.guidance,
            state.time_s(),
            Some(pose),
        );
        side.set_trajectory(trajectory);
        self.progress = MissionProgress {
            run: self.progress.run.wrapping_add(1).max(1),
            start_seq: seq,
            current_seq: seq,
            finished: false,
        };
        self.run_start_usec = state.time_usec;
        Ok(())
    }

    fn observe(&mut self, side: &VehicleSide) {
        if side.mode() != Mode::Mission || self.progress.run == 0 {
            return;
        }
        if let Some(step) = side.latest_step() {
            if step.sample.time_usec >= self.run_start_usec {
                self.progress.observe(&step.output.guidance);
            }
        }
    }
}

/// The GCS's view of the vehicle side for the length of one call.
struct Control<'a> {
    side: &'a mut VehicleSide,
    runner: &'a mut MissionRunner,
}

impl VehicleControl for Control<'_> {
    fn set_armed(&mut self, armed: bool) -> Result<(), Refusal> {
        if !armed {
            self.side.disarm();
            return Ok(());
        }
        let was_armed = self.side.is_armed();
        self.side
            .arm()
            .map_err(|denied| Refusal::temporarily_rejected(format!("arming refused: {denied}")))?;
        if !was_armed && self.side.mode() == Mode::Mission && !self.runner.progress.finished {
            // Armed in MISSION: fly on from where the vehicle is now, not from where the
            // trajectory went while it was disarmed.
            let seq = self.runner.progress.current_seq;
            self.runner.start(self.side, seq)?;
        }
        Ok(())
    }

    fn set_mode(&mut self, mode: FlightMode) -> Result<(), Refusal> {
        match mode {
            FlightMode::Hold => self.side.hold_here(),
            other => self.side.set_mode(other),
        }
        Ok(())
    }

    fn set_mission(&mut self, items: Arc<[MissionItem]>) {
        self.runner.items = items;
    }

    fn start_mission(&mut self, seq: u16) -> Result<(), Refusal> {
        self.runner.start(self.side, seq)
    }

    fn apply_tunables(&mut self, tunables: &Tunables) {
        self.side.set_controller_config(&tunables.controller);
        self.side
            .set_state_timeout(std::time::Duration::from_secs_f64(
                tunables.failsafe.state_timeout_s,
            ));
    }
}

/// The GCS link of a running service.
pub struct GcsEdge {
    socket: UdpSocket,
    gcs: Gcs,
    runner: MissionRunner,
    buffer: Vec<u8>,
    pub send_errors: u64,
}

impl GcsEdge {
    /// Binds `config.listen`; `tunables` start from the service's configuration.
    pub async fn bind(
        config: GcsConfig,
        controller: &crate::control::ControllerConfig,
        guidance: &GuidanceConfig,
        failsafe: FailsafeSettings,
        now: MonoTime,
    ) -> std::io::Result<GcsEdge> {
        let socket = UdpSocket::bind(config.listen).await?;
        let tunables = Tunables {
            controller: controller.clone(),
            telemetry: config.telemetry.clone(),
            failsafe,
        };
        Ok(GcsEdge {
            socket,
            gcs: Gcs::new(config, tunables, now),
            runner: MissionRunner::new(guidance.clone()),
            buffer: vec![0u8; 65_536],
            send_errors: 0,
        })
    }

    /// Binds the GCS link of a run: the scenario's gains and guidance as the starting
    /// parameters, the vehicle link's state timeout as the failsafe setting (what `serve` and
    /// the real-time SITL both do).
    pub async fn bind_for_run(
        config: GcsConfig,
        scenario: &crate::config::Scenario,
        link: &crate::service::config::LinkSettings,
        now: MonoTime,
    ) -> std::io::Result<GcsEdge> {
        let failsafe = FailsafeSettings {
            state_timeout_s: link.state_timeout.as_secs_f64(),
        };
        Self::bind(
            config,
            &scenario.controller,
            &scenario.guidance,
            failsafe,
            now,
        )
        .await
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    pub fn gcs(&self) -> &Gcs {
        &self.gcs
    }

    /// Waits for one datagram (its length and source).
    pub async fn recv(&mut self) -> std::io::Result<(usize, SocketAddr)> {
        self.socket.recv_from(&mut self.buffer).await
    }

    fn refresh(&mut self, side: &VehicleSide) {
        self.runner.observe(side);
        let status = side.status();
        let step = side.latest_step();
        let snapshot = VehicleSnapshot {
            state: side.latest_state().copied(),
            armed: status.armed,
            mode: status.mode,
            failsafe: status.failsafe,
            controller_kind: side.controller_config().kind,
            controller: step.map(|s| s.telemetry).unwrap_or_default(),
            mission: self.runner.progress,
            steps: status.counters.states,
            navigation: side.navigation_health(),
        };
        self.gcs.on_vehicle_step(&snapshot);
    }

    /// The datagram of `len` bytes just received from `from`.
    pub fn on_datagram(
        &mut self,
        len: usize,
        from: SocketAddr,
        side: &mut VehicleSide,
        now: MonoTime,
    ) {
        self.refresh(side);
        let mut control = Control {
            side,
            runner: &mut self.runner,
        };
        let bytes = &self.buffer[..len.min(self.buffer.len())];
        let out = self.gcs.on_datagram(bytes, from, now, &mut control);
        self.send(out);
    }

    /// The GCS timers (streams, retries, peer expiry).
    pub fn on_tick(&mut self, side: &mut VehicleSide, now: MonoTime) {
        self.refresh(side);
        let mut control = Control {
            side,
            runner: &mut self.runner,
        };
        let out = self.gcs.on_tick(now, &mut control);
        self.send(out);
    }

    /// Vehicle events (failsafe, control errors) as STATUSTEXT.
    pub fn on_events(&mut self, events: &[VehicleEvent]) {
        let mut out = Datagrams::new();
        for event in events {
            let severity = match event {
                VehicleEvent::FailsafeCleared { .. } => MavSeverity::MAV_SEVERITY_NOTICE,
                _ => MavSeverity::MAV_SEVERITY_CRITICAL,
            };
            self.gcs.statustext(severity, &event.to_string(), &mut out);
        }
        self.send(out);
    }

    /// One STATUSTEXT to every ground station (the ArduSub session's reports).
    pub fn statustext(&mut self, severity: MavSeverity, text: &str) {
        let mut out = Datagrams::new();
        self.gcs.statustext(severity, text, &mut out);
        self.send(out);
    }

    pub fn next_deadline(&self, now: MonoTime) -> MonoTime {
        self.gcs.next_deadline(now)
    }

    fn send(&mut self, datagrams: Datagrams) {
        for (to, bytes) in datagrams {
            // Never wait on a ground station: a full socket buffer drops the frame.
            if let Err(error) = self.socket.try_send_to(&bytes, to) {
                self.send_errors += 1;
                tracing::debug!(%to, %error, "gcs send failed");
            }
        }
    }
}
