<?xml version="1.0"?>
<!--
  rotorloc project MAVLink dialect.

  Message ids 45100-45199 (used by no upstream dialect). Messages above 255 need MAVLink 2.
  ESC_INFO (290) and ESC_STATUS (291) are copies of upstream common.xml, same field order and
  types (CRC extras 251 and 10), because pymavlink 2.4.50's bundled common.xml lacks them.
  The firmware-side contract of these messages is in firmware_params/README.md.
  The builder (sim/mavlink_dialect/build.py) combines this file with pymavlink's common.xml.
-->
<mavlink>
  <version>3</version>
  <enums>
    <enum name="ROTORLOC_PLAN_STATE">
      <description>What the flight controller's rotor phases are following.</description>
      <entry value="0" name="ROTORLOC_PLAN_STATE_NOMINAL"><description>No plan: no speed deviation is added to any motor.</description></entry>
      <entry value="1" name="ROTORLOC_PLAN_STATE_ARMED"><description>A plan is activated and waits for its start time.</description></entry>
      <entry value="2" name="ROTORLOC_PLAN_STATE_ACTIVE"><description>The rotors follow the plan.</description></entry>
      <entry value="3" name="ROTORLOC_PLAN_STATE_WATCHDOG"><description>The plan owner fell silent: rotors returned to nominal; a new activation is required.</description></entry>
    </enum>
    <enum name="ROTORLOC_PLAN_STAGE">
      <description>Which request a ROTORLOC_PHASE_PLAN_ACK answers.</description>
      <entry value="0" name="ROTORLOC_PLAN_STAGE_UPLOAD"><description>A ROTORLOC_PHASE_PLAN_ROTOR chunk.</description></entry>
      <entry value="1" name="ROTORLOC_PLAN_STAGE_ACTIVATE"><description>A ROTORLOC_PHASE_PLAN_ACTIVATE request.</description></entry>
      <entry value="2" name="ROTORLOC_PLAN_STAGE_STOP"><description>A ROTORLOC_PHASE_PLAN_STOP request.</description></entry>
      <entry value="3" name="ROTORLOC_PLAN_STAGE_WATCHDOG"><description>Unsolicited: the watchdog stopped the plan.</description></entry>
      <entry value="4" name="ROTORLOC_PLAN_STAGE_FINISHED"><description>Unsolicited: the plan left ACTIVE for another reason (e.g. disarm).</description></entry>
    </enum>
    <enum name="ROTORLOC_PLAN_RESULT">
      <description>Outcome of a plan request.</description>
      <entry value="0" name="ROTORLOC_PLAN_RESULT_ACCEPTED"><description>Done (for UPLOAD: the plan is complete and stored).</description></entry>
      <entry value="1" name="ROTORLOC_PLAN_RESULT_IN_PROGRESS"><description>UPLOAD chunk stored; more rotors are expected.</description></entry>
      <entry value="2" name="ROTORLOC_PLAN_RESULT_REJECTED"><description>Refused; see reason, rotor_index, value, limit, reason_text.</description></entry>
    </enum>
    <enum name="ROTORLOC_PLAN_REASON">
      <description>Why a plan request was refused (ROTORLOC_PLAN_RESULT_REJECTED) or stopped.</description>
      <entry value="0" name="ROTORLOC_PLAN_REASON_NONE"><description>Not rejected.</description></entry>
      <entry value="1" name="ROTORLOC_PLAN_REASON_MALFORMED"><description>A field is out of its declared range (rotor index, harmonic count, non-zero unused coefficient).</description></entry>
      <entry value="2" name="ROTORLOC_PLAN_REASON_NOT_FINITE"><description>A coefficient or the period is NaN or infinite.</description></entry>
      <entry value="3" name="ROTORLOC_PLAN_REASON_INCOMPLETE"><description>Activation of a plan id with rotors missing.</description></entry>
      <entry value="4" name="ROTORLOC_PLAN_REASON_CHECKSUM"><description>Activation checksum differs from the stored coefficients.</description></entry>
      <entry value="5" name="ROTORLOC_PLAN_REASON_UNKNOWN_PLAN"><description>No stored plan with this id.</description></entry>
      <entry value="6" name="ROTORLOC_PLAN_REASON_PERIOD"><description>Period outside what the firmware supports.</description></entry>
      <entry value="7" name="ROTORLOC_PLAN_REASON_SHAFT_RATE"><description>|Omega_c + phi_dot| exceeds omega_max somewhere in the period (limit code shaft_rate).</description></entry>
      <entry value="8" name="ROTORLOC_PLAN_REASON_PHASE_ACCEL"><description>|phi_ddot| exceeds alpha_max (phase_accel).</description></entry>
      <entry value="9" name="ROTORLOC_PLAN_REASON_MOTOR_RPM_LOW"><description>Motor speed falls below the motor/ESC minimum (motor_rpm_low).</description></entry>
      <entry value="10" name="ROTORLOC_PLAN_REASON_MOTOR_RPM_HIGH"><description>Motor speed rises above the motor/ESC maximum (motor_rpm_high).</description></entry>
      <entry value="11" name="ROTORLOC_PLAN_REASON_MOTOR_SLEW"><description>Speed slews faster than the ESC allows (motor_slew).</description></entry>
      <entry value="16" name="ROTORLOC_PLAN_REASON_MEAN_THRUST"><description>Keeping mean thrust nominal needs a hover-speed correction above the limit (mean_thrust).</description></entry>
      <entry value="17" name="ROTORLOC_PLAN_REASON_YAW_BALANCE"><description>Peak yaw-torque imbalance above the limit (yaw_balance).</description></entry>
      <entry value="18" name="ROTORLOC_PLAN_REASON_ROTOR_COUNT"><description>The plan's rotor count differs from the airframe's (rotor_count).</description></entry>
      <entry value="12" name="ROTORLOC_PLAN_REASON_START_TIME"><description>Start time in the past or too far in the future.</description></entry>
      <entry value="13" name="ROTORLOC_PLAN_REASON_NOT_OWNER"><description>Stop or activation from a component that does not own the running plan.</description></entry>
      <entry value="14" name="ROTORLOC_PLAN_REASON_DISABLED"><description>Phase modulation disabled on the flight controller (RLC_EN = 0).</description></entry>
      <entry value="15" name="ROTORLOC_PLAN_REASON_WATCHDOG"><description>Owner silent for longer than RLC_WDOG_TMO.</description></entry>
      <entry value="255" name="ROTORLOC_PLAN_REASON_OTHER"><description>Any other limit; see reason_text.</description></entry>
    </enum>
    <enum name="ROTORLOC_ROTOR_VALID" bitmask="true">
      <description>Per-rotor validity bits of ROTORLOC_ROTOR_PHASE.</description>
      <entry value="1" name="ROTORLOC_ROTOR_VALID_0"><description>Rotor 0 angle and rate valid.</description></entry>
      <entry value="2" name="ROTORLOC_ROTOR_VALID_1"><description>Rotor 1 angle and rate valid.</description></entry>
      <entry value="4" name="ROTORLOC_ROTOR_VALID_2"><description>Rotor 2 angle and rate valid.</description></entry>
      <entry value="8" name="ROTORLOC_ROTOR_VALID_3"><description>Rotor 3 angle and rate valid.</description></entry>
    </enum>
  </enums>
  <messages>
    <message id="290" name="ESC_INFO">
      <description>ESC information for lower rate streaming (upstream common.xml, byte-compatible).</description>
      <field type="uint8_t" name="index" instance="true">Index of the first ESC in this message. minValue = 0, maxValue = 60, increment = 4.</field>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (UNIX Epoch time or time since system boot).</field>
      <field type="uint16_t" name="counter">Counter of data packets received.</field>
      <field type="uint8_t" name="count">Total number of ESCs in all messages of this type.</field>
      <field type="uint8_t" name="connection_type">Connection type protocol for all ESC (ESC_CONNECTION_TYPE).</field>
      <field type="uint8_t" name="info" display="bitmask">Information regarding online/offline status of each ESC.</field>
      <field type="uint16_t[4]" name="failure_flags" display="bitmask">Bitmap of ESC failure flags (ESC_FAILURE_FLAGS).</field>
      <field type="uint32_t[4]" name="error_count">Number of reported errors by each ESC since boot.</field>
      <field type="int16_t[4]" name="temperature" units="cdegC">Temperature of each ESC. INT16_MAX: if data not supplied by ESC.</field>
    </message>
    <message id="291" name="ESC_STATUS">
      <description>ESC information for higher rate streaming (upstream common.xml, byte-compatible).</description>
      <field type="uint8_t" name="index" instance="true">Index of the first ESC in this message. minValue = 0, maxValue = 60, increment = 4.</field>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (UNIX Epoch time or time since system boot).</field>
      <field type="int32_t[4]" name="rpm" units="rpm">Reported motor RPM from each ESC (negative for reverse rotation).</field>
      <field type="float[4]" name="voltage" units="V">Voltage measured from each ESC.</field>
      <field type="float[4]" name="current" units="A">Current measured from each ESC.</field>
    </message>
    <message id="45100" name="ROTORLOC_ROTOR_PHASE">
      <description>Shaft angle and rate of each rotor, all latched at one instant (time_usec). Angles are measured along each rotor's own spin direction, so they increase for every rotor.</description>
      <field type="uint64_t" name="time_usec" units="us">Flight-controller time since boot at which every field was latched.</field>
      <field type="float[4]" name="angle" units="rad">Measured shaft angle of rotor r, wrapped to [0, 2 pi): an encoder or hall/index count latched with its timestamp (absolute), or on boards without angle sensing the integral of bidirectional-DShot rpm (unknown, drifting constant).</field>
      <field type="float[4]" name="angular_velocity" units="rad/s">Shaft rate of rotor r (Omega + phi_dot), positive along its spin.</field>
      <field type="float[4]" name="phase" units="rad">Realized phase phi_r = shaft angle minus nominal Omega t, wrapped to [-pi, pi).</field>
      <field type="float[4]" name="phase_cmd" units="rad">Integral of the commanded speed deviation (added after the control allocator), wrapped to [-pi, pi): offset + (Omega_c - Omega) t + phi_r(t) while a plan runs; held after it stops.</field>
      <field type="uint16_t" name="plan_id">Id of the plan being followed, 0 when nominal.</field>
      <field type="uint8_t" name="plan_state" enum="ROTORLOC_PLAN_STATE">What the rotors follow.</field>
      <field type="uint8_t" name="valid" enum="ROTORLOC_ROTOR_VALID" display="bitmask">Bit r set: rotor r's angle and rate are valid.</field>
      <field type="float" name="plan_time" units="s">Time since the plan's start, modulo its period; 0 when nominal.</field>
    </message>
    <message id="45101" name="ROTORLOC_PHASE_PLAN_ROTOR">
      <description>One rotor's harmonic coefficients of a phase-modulation plan: phi_dot_r(t) = sum_k beta[k-1] cos(2 pi k t / period_s), phi_r(t) = offset_rad + sum_k beta[k-1] (period_s / 2 pi k) sin(2 pi k t / period_s). A plan is stored once every rotor 0..n_rotors-1 arrived with the same plan_id, n_rotors, n_harmonics and period_s.</description>
      <field type="uint8_t" name="target_system">System ID of the flight controller.</field>
      <field type="uint8_t" name="target_component">Component ID of the flight controller.</field>
      <field type="uint16_t" name="plan_id">Plan id chosen by the sender, 1..65535.</field>
      <field type="uint8_t" name="rotor_index">Rotor this chunk is for, 0..n_rotors-1.</field>
      <field type="uint8_t" name="n_rotors">Rotors in the plan (4 for a quadrotor).</field>
      <field type="uint8_t" name="n_harmonics">Used coefficients K, 1..16; beta[K..15] must be 0.</field>
      <field type="float" name="period_s" units="s">Modulation period T_p.</field>
      <field type="float[16]" name="beta" units="rad/s">beta_rk for k = 1..16.</field>
      <field type="float" name="offset_rad" units="rad">Constant phase offset c_r added to phi_r(t) (PhasePlan.offset_rad).</field>
    </message>
    <message id="45102" name="ROTORLOC_PHASE_PLAN_ACTIVATE">
      <description>Atomically switch all rotors to a stored plan at start_time_usec. The flight controller re-checks every limit before accepting.</description>
      <field type="uint8_t" name="target_system">System ID of the flight controller.</field>
      <field type="uint8_t" name="target_component">Component ID of the flight controller.</field>
      <field type="uint16_t" name="plan_id">Stored plan to activate.</field>
      <field type="uint32_t" name="checksum">CRC-32 (IEEE 802.3, zlib.crc32) of the plan as little-endian float32: period_s, then for each rotor 0..R-1 its K coefficients beta followed by its offset_rad.</field>
      <field type="uint64_t" name="start_time_usec" units="us">Flight-controller time since boot at which t = 0 of the plan falls; 0: as soon as accepted.</field>
    </message>
    <message id="45103" name="ROTORLOC_PHASE_PLAN_STOP">
      <description>Return every rotor to its nominal phase rate, holding its current phase.</description>
      <field type="uint8_t" name="target_system">System ID of the flight controller.</field>
      <field type="uint8_t" name="target_component">Component ID of the flight controller.</field>
      <field type="uint16_t" name="plan_id">Plan to stop; 0: whatever runs.</field>
    </message>
    <message id="45104" name="ROTORLOC_PHASE_PLAN_ACK">
      <description>Answer to ROTORLOC_PHASE_PLAN_ROTOR / _ACTIVATE / _STOP, or an unsolicited notice (watchdog).</description>
      <field type="uint8_t" name="target_system">System ID of the requester.</field>
      <field type="uint8_t" name="target_component">Component ID of the requester.</field>
      <field type="uint16_t" name="plan_id">Plan the answer is about.</field>
      <field type="uint8_t" name="stage" enum="ROTORLOC_PLAN_STAGE">Which request is answered.</field>
      <field type="uint8_t" name="result" enum="ROTORLOC_PLAN_RESULT">Outcome.</field>
      <field type="uint8_t" name="reason" enum="ROTORLOC_PLAN_REASON">Why refused; NONE when accepted.</field>
      <field type="uint8_t" name="rotor_index">Rotor the reason concerns; 255: not rotor-specific.</field>
      <field type="float" name="value">Offending value in the unit of the limit (NaN if none).</field>
      <field type="float" name="limit">Limit it broke (NaN if none).</field>
      <field type="uint64_t" name="time_usec" units="us">Flight-controller time of the answer; for ACTIVATE accepted: the plan's effective start.</field>
      <field type="char[50]" name="reason_text">Human-readable reason, NUL-padded.</field>
    </message>
  </messages>
</mavlink>
