#![allow(dead_code)]

use auvpilot_dialect::auvpilot::*;
use auvpilot_dialect::codec::MavMessage;

pub fn controller_state() -> MavMessage {
    MavMessage::AUV_CONTROLLER_STATE(AUV_CONTROLLER_STATE_DATA {
        time_boot_ms: 123_456,
        controller: AuvControllerKind::AUV_CONTROLLER_KIND_CI_DLASMC,
        sliding_surface: [0.1, -0.2, 0.3],
        adaptive_gain: [12.5, 13.5, 4.25],
        adaptation_rate: [-1.0, 2.0, f32::MIN_POSITIVE],
        equivalent_control: [100.0, -50.0, 7.5],
        wrench: [120.0, -40.0, 9.0],
        tracking_error: [0.5, -0.25, 0.01],
    })
}

pub fn wrench_setpoint() -> MavMessage {
    MavMessage::AUV_WRENCH_SETPOINT(AUV_WRENCH_SETPOINT_DATA {
        time_usec: 9_876_543_210,
        surge_force_n: 55.5,
        sway_force_n: -12.25,
        yaw_moment_nm: 3.0,
        saturated: 1,
    })
}

pub fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0x0404_0000,
        mavtype: MavType::MAV_TYPE_SUBMARINE,
        autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

pub fn local_position() -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: 42_000,
        x: 10.5,
        y: -3.25,
        z: 2.0,
        vx: 0.5,
        vy: -0.1,
        vz: 0.0,
    })
}

pub fn actuator_controls() -> MavMessage {
    let mut controls = [0.0f32; 16];
    controls[..6].copy_from_slice(&[0.5, -0.5, 1.0, -1.0, 0.25, 0.0]);
    MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
        time_usec: 1_000_000,
        flags: HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
        controls,
        mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    })
}

pub fn mission_item() -> MavMessage {
    MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
        param1: 2.0,
        param2: 0.0,
        param3: -15.0,
        param4: f32::NAN,
        x: 100_000,
        y: -250_000,
        z: 0.0,
        seq: 1,
        command: MavCmd::MAV_CMD_NAV_LOITER_TURNS,
        target_system: 1,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_LOCAL_NED,
        current: 0,
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}

pub fn samples() -> Vec<MavMessage> {
    vec![
        controller_state(),
        wrench_setpoint(),
        heartbeat(),
        local_position(),
        actuator_controls(),
        mission_item(),
    ]
}

/// Equality that treats NaN as equal to NaN (bit-exact float fields), via Debug output.
pub fn same(a: &MavMessage, b: &MavMessage) -> bool {
    format!("{a:?}") == format!("{b:?}")
}
