<?xml version="1.0"?>
<!--
  auvpilot dialect: MAVLink common set plus the autopilot's own controller messages.

  Message id range: 31000 - 31099 is reserved for auvpilot.
  Why this range: MAVLink 2 ids are 24-bit, so any id up to 16777215 can be used. Every XML in
  message_definitions/v1.0/ of the rust-mavlink crate 0.21.0 (the standard dialects: common,
  standard, minimal, development, ardupilotmega, ASLUAV, AVSSUAS, csAirLink, cubepilot, icarous,
  loweheiser, marsh, paparazzi, python_array_test, stemstudios, storm32, test, ualberta, uAvionix,
  all) was grepped for message ids. The ids in use are 0-515 (common/standard/minimal/development
  and the dialect blocks below 256), 8002-8016, 9000-9005, 10001-10008, 10151, 11000-11060,
  12900-12920, 17000-17158, 42000-42001, 50001-50005, 52000-52601 and 60000-60047 (AVSSUAS
  reserves 60050-60099); no id lies between 17159 and 41999. 31000 - 31099 sits in the middle of that unused gap, far from every
  allocated block and their growth room, and stays below 65536 for tools that keep message ids
  in 16 bits. Ids 31003 - 31099 are free for future auvpilot messages.
  Enum AUV_CONTROLLER_KIND is ours as well; no standard dialect defines an enum of that name.
-->
<mavlink>
  <include>common.xml</include>
  <version>1</version>
  <dialect>0</dialect>
  <enums>
    <enum name="AUV_CONTROLLER_KIND">
      <description>Horizontal-plane tracking controller running on the AUV.</description>
      <entry value="0" name="AUV_CONTROLLER_KIND_DLASMC">
        <description>Double-loop adaptive sliding mode controller.</description>
      </entry>
      <entry value="1" name="AUV_CONTROLLER_KIND_FIXED_SMC">
        <description>Sliding mode controller with fixed (non-adaptive) switching gains.</description>
      </entry>
      <entry value="2" name="AUV_CONTROLLER_KIND_PID">
        <description>PID controller (baseline).</description>
      </entry>
      <entry value="3" name="AUV_CONTROLLER_KIND_DLASMC_PLUS">
        <description>Double-loop adaptive sliding mode controller, extended variant.</description>
      </entry>
      <entry value="4" name="AUV_CONTROLLER_KIND_CI_DLASMC">
        <description>Double-loop adaptive sliding mode controller with conditional integration.</description>
      </entry>
      <entry value="5" name="AUV_CONTROLLER_KIND_FFTC">
        <description>Adaptive nonsingular fast terminal sliding mode tracker (finite-time), the class of the paper's FFTC comparator.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="31000" name="AUV_CONTROLLER_STATE">
      <description>Internal state of the AUV tracking controller for one control step, in the horizontal plane (surge x, sway y, yaw psi). Array element order is always (x, y, psi).</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Vehicle time of the state this control step answers (time since vehicle start, from the state messages, not the wall clock).</field>
      <field type="uint8_t" name="controller" enum="AUV_CONTROLLER_KIND">Controller that produced this state.</field>
      <field type="float[3]" name="sliding_surface">Sliding surface values s (x, y, psi): m/s, m/s, rad/s (FFTC's terminal surface: m, m, rad).</field>
      <field type="float[3]" name="adaptive_gain">Adaptive switching gains k (x, y, psi), in virtual-control units (earth-frame acceleration): m/s^2, m/s^2, rad/s^2. For the fixed-gain SMC: its gain K. For FFTC: its switching bound k_hat + k0.</field>
      <field type="float[3]" name="adaptation_rate">First-layer adaptation rates rho = r0 + r_c, the magnitude of dk/dt (x, y, psi): m/s^3, m/s^3, rad/s^3. For FFTC: the rate of its adaptive bound, dk_hat/dt.</field>
      <field type="float[3]" name="equivalent_control">Equivalent control estimate u_eq (x, y, psi), earth frame: m/s^2, m/s^2, rad/s^2. For FFTC: the nominal-model part of its acceleration command.</field>
      <field type="float[3]" name="wrench">Commanded wrench tau (surge force, sway force, yaw moment), body frame: N, N, N*m.</field>
      <field type="float[3]" name="tracking_error">Tracking error (x, y, psi): m, m, rad.</field>
    </message>
    <message id="31002" name="AUV_STATE">
      <description>Vehicle state from the plant (simulator or vehicle bridge) on the vehicle link, in double precision: LOCAL_POSITION_NED carries positions as float, whose 7.6 um steps at 100 m add measurable chattering to a sliding-mode controller. Sent alongside ATTITUDE and LOCAL_POSITION_NED; an autopilot that gets it uses it instead of them.</description>
      <field type="uint64_t" name="time_usec" units="us">Vehicle time of the state (simulation time in SITL).</field>
      <field type="double" name="x" units="m">North position, local NED.</field>
      <field type="double" name="y" units="m">East position, local NED.</field>
      <field type="double" name="yaw" units="rad">Heading, clockwise from north, in (-pi, pi].</field>
      <field type="double" name="vx" units="m/s">North velocity, earth frame.</field>
      <field type="double" name="vy" units="m/s">East velocity, earth frame.</field>
      <field type="double" name="yawspeed" units="rad/s">Yaw rate.</field>
    </message>
    <message id="31001" name="AUV_WRENCH_SETPOINT">
      <description>Wrench setpoint computed by the autopilot for one vehicle state, sent alongside the per-thruster HIL_ACTUATOR_CONTROLS for visibility.</description>
      <field type="uint64_t" name="time_usec" units="us">Time stamp of the state message this setpoint answers (vehicle time, copied from the state).</field>
      <field type="float" name="surge_force_n">Surge force, body frame: N.</field>
      <field type="float" name="sway_force_n">Sway force, body frame: N.</field>
      <field type="float" name="yaw_moment_nm">Yaw moment, body frame: N*m.</field>
      <field type="uint8_t" name="saturated">1 if any thruster command was saturated (clipped to [-1, 1]) when allocating this wrench, else 0.</field>
    </message>
    <message id="31003" name="AUV_LOCKSTEP_TICK">
      <description>Lockstep SITL: the plant (our simulator) has advanced to a control instant of the autopilot and waits for its answer. Sent after the state messages due by that instant (in the same datagram), whether or not a sample is due. The autopilot fuses what arrived, runs one control step at time_usec and answers with HIL_ACTUATOR_CONTROLS stamped time_usec; the plant advances only then. A plant that runs on its own clock never sends it.</description>
      <field type="uint64_t" name="time_usec" units="us">Plant time of the control instant (simulation time).</field>
    </message>
  </messages>
</mavlink>
