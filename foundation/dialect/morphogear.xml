<?xml version="1.0"?>
<!--
  The MorphoGear companion's MAVLink dialect: the commands component 1/191 answers and the status
  message it publishes. It includes ardupilotmega.xml, so one generated library decodes the whole
  session (the flight controller's messages and the companion's).

  Ids: 61000-61099 for both commands (MAV_CMD) and messages. The range lies outside every range
  mavlink/mavlink's all.xml allocates to a dialect (common.xml 0-39999 for commands and 300-10000
  for messages, and the vendor blocks up to 60099) and outside the block it allocates from next
  (upwards from 52100, below 60000). docs/dialect.md says why, and
  tests/foundation/test_dialect.py checks that no definition file pymavlink ships uses an id in it.

  The library is never kept in the source tree: foundation.dialect generates it from this file
  with pymavlink's mavgen on first use (into a cache folder keyed by this file's hash and the
  pymavlink version).
-->
<mavlink>
  <include>ardupilotmega.xml</include>
  <enums>
    <enum name="MORPHOGEAR_GAIT">
      <description>The gaits the companion walks (WALK and WALK_TO param3, MORPHOGEAR_STATUS.gait).</description>
      <entry value="0" name="MORPHOGEAR_GAIT_TROT">
        <description>Trot: two opposite legs support while the body moves by hip-yaw rotation about them.</description>
      </entry>
      <entry value="1" name="MORPHOGEAR_GAIT_CANTER">
        <description>Canter: every foot runs a closed loop (ground segment and spiral), legs of a pair half a cycle apart.</description>
      </entry>
      <entry value="2" name="MORPHOGEAR_GAIT_GALLOP">
        <description>Gallop: a trot-style support pair with the canter's motion of the other two legs.</description>
      </entry>
      <entry value="3" name="MORPHOGEAR_GAIT_CANTER_ASSISTED">
        <description>The canter's legs with a straight body; walks only with rotor assist set (ROTOR_ASSIST).</description>
      </entry>
    </enum>
    <enum name="MORPHOGEAR_WALK_FRAME">
      <description>The frame of WALK's direction (param2).</description>
      <entry value="0" name="MORPHOGEAR_WALK_FRAME_BODY">
        <description>Body frame: 0 deg forward, 90 deg right.</description>
      </entry>
      <entry value="1" name="MORPHOGEAR_WALK_FRAME_LOCAL_NED">
        <description>Local NED: the direction is a bearing, turned into the body frame with the FC's latest yaw.</description>
      </entry>
    </enum>
    <enum name="MORPHOGEAR_CANTER_PLAN">
      <description>What a canter walks when rotor assist is set (WALK and WALK_TO param6).</description>
      <entry value="0" name="MORPHOGEAR_CANTER_PLAN_AUTO">
        <description>A canter with enough rotor assist walks the straight-body plan (MORPHOGEAR_GAIT_CANTER_ASSISTED).</description>
      </entry>
      <entry value="1" name="MORPHOGEAR_CANTER_PLAN_AS_ASKED">
        <description>Walk the gait as asked, with or without assist.</description>
      </entry>
    </enum>
    <enum name="MORPHOGEAR_STATE">
      <description>The companion supervisor's state.</description>
      <entry value="1" name="MORPHOGEAR_STATE_ON_GROUND">
        <description>Standing on the ground, motors disarmed.</description>
      </entry>
      <entry value="2" name="MORPHOGEAR_STATE_ARMING">
        <description>Motors armed on the ground, before takeoff.</description>
      </entry>
      <entry value="3" name="MORPHOGEAR_STATE_IN_FLIGHT">
        <description>In the air, legs in the landing-gear pose.</description>
      </entry>
      <entry value="4" name="MORPHOGEAR_STATE_LANDING">
        <description>Descending to land, legs pre-shaped.</description>
      </entry>
      <entry value="5" name="MORPHOGEAR_STATE_LANDED">
        <description>Touched down; the motors may still be armed.</description>
      </entry>
      <entry value="6" name="MORPHOGEAR_STATE_WALKING">
        <description>A gait or a turn runs.</description>
      </entry>
      <entry value="7" name="MORPHOGEAR_STATE_GRASPING">
        <description>One leg is handed to manipulation.</description>
      </entry>
      <entry value="8" name="MORPHOGEAR_STATE_ROTOR_WALKING">
        <description>Walking with the rotors carrying part of the weight.</description>
      </entry>
      <entry value="9" name="MORPHOGEAR_STATE_PREPARING_TAKEOFF">
        <description>Legs returning to the landing-gear pose, grippers opening.</description>
      </entry>
      <entry value="10" name="MORPHOGEAR_STATE_CALIBRATING">
        <description>The hip-yaw calibration routine on four feet, then the fit.</description>
      </entry>
    </enum>
    <enum name="MORPHOGEAR_FAULT" bitmask="true">
      <description>Active faults of the companion (MORPHOGEAR_STATUS.faults).</description>
      <entry value="1" name="MORPHOGEAR_FAULT_FC_LINK_LOST">
        <description>No heartbeat from the flight controller.</description>
      </entry>
      <entry value="2" name="MORPHOGEAR_FAULT_GCS_LINK_LOST">
        <description>No heartbeat from any script or ground station.</description>
      </entry>
      <entry value="4" name="MORPHOGEAR_FAULT_SERVO_FAULT">
        <description>A servo does not answer, or reports a hardware error; the legs hold the safe stance.</description>
      </entry>
      <entry value="8" name="MORPHOGEAR_FAULT_BATTERY_LOW">
        <description>The flight controller reports a low battery.</description>
      </entry>
    </enum>
    <enum name="MORPHOGEAR_MOTION">
      <description>What the gait engine is doing (MORPHOGEAR_STATUS.motion).</description>
      <entry value="0" name="MORPHOGEAR_MOTION_STANDING">
        <description>Standing still.</description>
      </entry>
      <entry value="1" name="MORPHOGEAR_MOTION_STARTING">
        <description>The transition from standing into a gait.</description>
      </entry>
      <entry value="2" name="MORPHOGEAR_MOTION_WALKING">
        <description>Walking or turning.</description>
      </entry>
      <entry value="3" name="MORPHOGEAR_MOTION_STOPPING">
        <description>The transition from a gait back to standing.</description>
      </entry>
      <entry value="4" name="MORPHOGEAR_MOTION_MOVING">
        <description>The legs move to a pose (stance, landing pose, the calibration routine).</description>
      </entry>
      <entry value="5" name="MORPHOGEAR_MOTION_HALTED">
        <description>Halted where the legs were (a fault or a lost link).</description>
      </entry>
      <entry value="6" name="MORPHOGEAR_MOTION_LIMB_MOVING">
        <description>A leg handed to manipulation is moving.</description>
      </entry>
      <entry value="7" name="MORPHOGEAR_MOTION_LIMB">
        <description>A leg handed to manipulation holds its target.</description>
      </entry>
    </enum>
    <enum name="MORPHOGEAR_GRIPPER_STATE">
      <description>What a gripper is doing, as the companion judges it from its servo.</description>
      <entry value="0" name="MORPHOGEAR_GRIPPER_STATE_UNKNOWN">
        <description>No feedback yet, or the servo is faulted.</description>
      </entry>
      <entry value="1" name="MORPHOGEAR_GRIPPER_STATE_OPEN">
        <description>Opened, or opening.</description>
      </entry>
      <entry value="2" name="MORPHOGEAR_GRIPPER_STATE_CLOSING">
        <description>Closing (or closed), not yet judged.</description>
      </entry>
      <entry value="3" name="MORPHOGEAR_GRIPPER_STATE_HOLDING">
        <description>Closed on something: stopped short of closed, under load.</description>
      </entry>
      <entry value="4" name="MORPHOGEAR_GRIPPER_STATE_EMPTY">
        <description>Closed on nothing: reached the closed position without load.</description>
      </entry>
      <entry value="5" name="MORPHOGEAR_GRIPPER_STATE_SLIPPED">
        <description>Was holding, then closed further or lost its load.</description>
      </entry>
    </enum>
    <enum name="MORPHOGEAR_ESTIMATE_FLAGS" bitmask="true">
      <description>The ground estimate's quality flags (MORPHOGEAR_STATUS.estimate_flags).</description>
      <entry value="1" name="MORPHOGEAR_ESTIMATE_FLAGS_RUNNING">
        <description>The ground-pose filter runs (on the ground, started from the FC's local position); without it the pose fields are NaN.</description>
      </entry>
      <entry value="2" name="MORPHOGEAR_ESTIMATE_FLAGS_EXTERNAL_FRESH">
        <description>An external pose (mocap or vision) arrived within the last second.</description>
      </entry>
    </enum>
    <enum name="MAV_CMD">
      <entry value="61000" name="MAV_CMD_MORPHOGEAR_WALK" hasLocation="false" isDestination="false">
        <description>Walk a distance in a direction without turning. Long-running: IN_PROGRESS acks with progress, then ACCEPTED (done), FAILED or CANCELLED. Refused (DENIED, with a STATUSTEXT reason) in the air, with a gripper closed, a leg in manipulation, a servo fault and the other guards of docs/protocol.md.</description>
        <param index="1" label="Distance" units="m" minValue="0" maxValue="50">Distance to walk, greater than 0.</param>
        <param index="2" label="Direction" units="deg" minValue="-360" maxValue="360">Direction: body frame 0 forward, 90 right; or a NED bearing (param5).</param>
        <param index="3" label="Gait" enum="MORPHOGEAR_GAIT">Gait.</param>
        <param index="4" label="Speed" minValue="0" maxValue="2">Speed as a fraction of the gait's nominal speed; 0 or NaN: 1.</param>
        <param index="5" label="Frame" enum="MORPHOGEAR_WALK_FRAME">Frame of the direction; NaN: body.</param>
        <param index="6" label="Canter Plan" enum="MORPHOGEAR_CANTER_PLAN">Canter plan; NaN: auto.</param>
        <param index="7" label="Request Id" minValue="0" maxValue="16777215" increment="1">A whole number a sender keeps for the retries of one command (0 or NaN: none).</param>
      </entry>
      <entry value="61001" name="MAV_CMD_MORPHOGEAR_STOP_AND_STAND" hasLocation="false" isDestination="false">
        <description>Stop any gait or limb motion at its next safe point and stand, or prepare takeoff. Long-running.</description>
        <param index="1" label="Takeoff Pose" minValue="0" maxValue="1" increment="1">0: stand in place; 1: prepare takeoff (stance, every gripper open).</param>
        <param index="7" label="Request Id" minValue="0" maxValue="16777215" increment="1">Request id, as MAV_CMD_MORPHOGEAR_WALK.</param>
      </entry>
      <entry value="61002" name="MAV_CMD_MORPHOGEAR_TURN" hasLocation="false" isDestination="false">
        <description>Turn in place. Long-running; refused as a walk is.</description>
        <param index="1" label="Yaw" units="deg" minValue="-360" maxValue="360">Angle to turn, nonzero, positive clockwise seen from above.</param>
        <param index="2" label="Speed" minValue="0" maxValue="2">Speed fraction, as MAV_CMD_MORPHOGEAR_WALK.</param>
        <param index="7" label="Request Id" minValue="0" maxValue="16777215" increment="1">Request id, as MAV_CMD_MORPHOGEAR_WALK.</param>
      </entry>
      <entry value="61003" name="MAV_CMD_MORPHOGEAR_ROTOR_ASSIST" hasLocation="false" isDestination="false">
        <description>Set the share of the weight the rotors carry from the next walk on. Answered at once.</description>
        <param index="1" label="Weight Fraction" minValue="0" maxValue="1">Share of the weight, in [0, 1); NaN: the default of assist.toml.</param>
        <param index="2" label="Enable" minValue="0" maxValue="1" increment="1">1 enable, 0 disable.</param>
        <param index="7" label="Request Id" minValue="0" maxValue="16777215" increment="1">Request id, as MAV_CMD_MORPHOGEAR_WALK.</param>
      </entry>
      <entry value="61004" name="MAV_CMD_MORPHOGEAR_LIMB_MOVE" hasLocation="false" isDestination="false">
        <description>Hand one leg to manipulation and move its foot to a point of the body frame (FRD), or return it to stance. Long-running.</description>
        <param index="1" label="Leg" minValue="1" maxValue="4" increment="1">Leg 1 right_front, 2 right_hind, 3 left_hind, 4 left_front.</param>
        <param index="2" label="X" units="m" minValue="-1" maxValue="1">Foot target x, body frame (forward).</param>
        <param index="3" label="Y" units="m" minValue="-1" maxValue="1">Foot target y, body frame (right).</param>
        <param index="4" label="Z" units="m" minValue="-1" maxValue="1">Foot target z, body frame (down).</param>
        <param index="5" label="Move" minValue="0" maxValue="1" increment="1">1 move to the target; 0 return the leg to stance (params 2-4 ignored).</param>
        <param index="7" label="Request Id" minValue="0" maxValue="16777215" increment="1">Request id, as MAV_CMD_MORPHOGEAR_WALK.</param>
      </entry>
      <entry value="61005" name="MAV_CMD_MORPHOGEAR_CALIBRATE" hasLocation="false" isDestination="false">
        <description>The hip-yaw zero calibration on four feet: the body-shift routine, the fit, and optionally the params folder's calibration.toml. Long-running; the result goes out as STATUSTEXT lines starting "calibration:". Needs the robot standing idle, disarmed, grippers open, and a fresh external pose.</description>
        <param index="1" label="Save" minValue="0" maxValue="1" increment="1">0 dry run (fit and report), 1 write calibration.toml (applied at the next start).</param>
        <param index="2" label="Hold" units="s" minValue="0.3" maxValue="10">Hold time per pose; 0 or NaN: 0.8.</param>
        <param index="3" label="Move" units="s" minValue="0.3" maxValue="10">Move time per pose; 0 or NaN: 1.2.</param>
        <param index="4" label="Max Sigma" units="deg" minValue="0.01" maxValue="5">Largest accepted standard error of the fit; 0 or NaN: 0.5.</param>
        <param index="7" label="Request Id" minValue="0" maxValue="16777215" increment="1">Request id, as MAV_CMD_MORPHOGEAR_WALK.</param>
      </entry>
      <entry value="61006" name="MAV_CMD_MORPHOGEAR_WALK_TO" hasLocation="false" isDestination="false">
        <description>Walk to a point on the ground by the companion's ground estimate (local NED, the FC's LOCAL_POSITION_NED frame), keeping the line, with up to two short trot legs for what is left. Long-running; FAILED with the distance left if not within the acceptance radius. Send it as COMMAND_LONG: COMMAND_INT carries param5 as an integer.</description>
        <param index="1" label="North" units="m">Target north, local NED.</param>
        <param index="2" label="East" units="m">Target east, local NED.</param>
        <param index="3" label="Gait" enum="MORPHOGEAR_GAIT">Gait of the first leg.</param>
        <param index="4" label="Speed" minValue="0" maxValue="2">Speed fraction, as MAV_CMD_MORPHOGEAR_WALK.</param>
        <param index="5" label="Acceptance Radius" units="m" minValue="0.01" maxValue="1">Acceptance radius; 0 or NaN: 0.05.</param>
        <param index="6" label="Canter Plan" enum="MORPHOGEAR_CANTER_PLAN">Canter plan; NaN: auto.</param>
        <param index="7" label="Request Id" minValue="0" maxValue="16777215" increment="1">Request id, as MAV_CMD_MORPHOGEAR_WALK.</param>
      </entry>
      <entry value="61007" name="MAV_CMD_MORPHOGEAR_SERVO_REBOOT" hasLocation="false" isDestination="false">
        <description>Reboot one servo (clears a latched hardware error; its torque comes back on after the boot). Refused while a motion runs or while that servo's leg carries weight. Long-running.</description>
        <param index="1" label="Servo Id" minValue="1" maxValue="253" increment="1">Servo id, as the servo map names it.</param>
        <param index="7" label="Request Id" minValue="0" maxValue="16777215" increment="1">Request id, as MAV_CMD_MORPHOGEAR_WALK.</param>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="61000" name="MORPHOGEAR_STATUS">
      <description>The companion's state, sent by component 1/191 at a fixed rate (5 Hz by default): supervisor, gait engine, joints, feet, grippers, faults and the ground estimate. Legs in params order (1 right_front, 2 right_hind, 3 left_hind, 4 left_front), joints per leg hip yaw, hip pitch, knee.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Companion's monotonic clock (the clock of its joint CSV).</field>
      <field type="uint8_t" name="state" enum="MORPHOGEAR_STATE">Supervisor state.</field>
      <field type="uint16_t" name="faults" enum="MORPHOGEAR_FAULT" display="bitmask">Active faults.</field>
      <field type="uint8_t" name="motion" enum="MORPHOGEAR_MOTION">What the gait engine is doing.</field>
      <field type="uint8_t" name="gait" enum="MORPHOGEAR_GAIT" invalid="UINT8_MAX">Gait of the running (or last) walk; UINT8_MAX: none.</field>
      <field type="float" name="phase">Gait phase in [0, 1) while walking, else 0.</field>
      <field type="uint16_t" name="cycle">Gait cycles completed of the running command.</field>
      <field type="uint16_t" name="cycles_total">Gait cycles the running command plans.</field>
      <field type="float" name="walked" units="m">Distance walked in the running (or last) command.</field>
      <field type="uint16_t" name="command">Id of the running long-running command; 0: none.</field>
      <field type="uint8_t" name="progress" units="%">Progress of the running long-running command.</field>
      <field type="float[12]" name="joint_position" units="rad" invalid="[NaN]">Measured joint angles (leg-major); NaN: no fresh feedback.</field>
      <field type="int16_t[12]" name="joint_load" units="d%" invalid="[INT16_MAX]">Servo load, signed, of its maximum (the last health read of each servo); INT16_MAX: not read yet.</field>
      <field type="float[4]" name="gripper_position" units="rad" invalid="[NaN]">Measured gripper angles; NaN: no fresh feedback.</field>
      <field type="uint8_t[4]" name="gripper_state" enum="MORPHOGEAR_GRIPPER_STATE">What each gripper is doing.</field>
      <field type="uint8_t" name="foot_contact" display="bitmask">Feet the gait plans in stance now: bit 0 leg 1 ... bit 3 leg 4.</field>
      <field type="uint8_t" name="foot_loaded" display="bitmask">Feet whose knee servo load says they carry weight: bit 0 leg 1 ... bit 3 leg 4.</field>
      <field type="float" name="ground_north" units="m" invalid="NaN">Ground estimate, north (local NED).</field>
      <field type="float" name="ground_east" units="m" invalid="NaN">Ground estimate, east (local NED).</field>
      <field type="float" name="ground_yaw" units="rad" invalid="NaN">Ground estimate, yaw (NED, clockwise from north).</field>
      <field type="float" name="ground_sigma" units="m" invalid="NaN">Ground estimate quality: its larger horizontal one-sigma.</field>
      <field type="uint8_t" name="estimate_flags" enum="MORPHOGEAR_ESTIMATE_FLAGS" display="bitmask">Ground estimate flags.</field>
    </message>
  </messages>
</mavlink>
