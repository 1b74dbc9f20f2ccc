<?xml version="1.0"?>
<!--
  flightbench's additions to the F-16 of the jsbsim package, run by JSBSim inside every
  FGFDMExec::Run (aircraft/jsbsim_f16.py loads them with the model; module docstring,
  "JSBSim systems"). In a frame FGPropagate integrates first; then these channels run,
  then the F-16's own flight-control channels, all on the state just integrated.

  The switches, gains and limits below are placeholders: JSBSimF16 sets them after loading.
-->
<system name="flightbench">

  <!-- Wings-leveller: aileron = -k_phi phi - k_p p (rad, rad/s), on fcs/aileron-cmd-norm. -->
  <property value="0">flightbench/lateral-hold/enabled</property>
  <property value="0">flightbench/lateral-hold/k-phi</property>
  <property value="0">flightbench/lateral-hold/k-p</property>
  <property value="0">flightbench/lateral-hold/next-aileron-cmd-norm</property>

  <!-- Elevator actuator in front of the model's own (rate-limited) one, stick units. -->
  <property value="0">flightbench/elevator-actuator/enabled</property>
  <property value="0">flightbench/elevator-actuator/cmd-norm</property>
  <property value="1">flightbench/elevator-actuator/lag-rad_sec</property>
  <property value="1">flightbench/elevator-actuator/rate-limit-norm_sec</property>

  <!--
    The command takes effect one frame late, as it did when Python set it between frames:
    FGPropagate runs first in a frame, so the state read here is this frame's, and the
    command the F-16's roll channel flies in frame k is the one computed from the state at
    the end of frame k-1. The first component hands on the last frame's command, the
    others compute the next one (a <delay> of one frame gives none in JSBSim 1.3.3: its
    buffer is written and read in the same frame).
  -->
  <channel name="Lateral hold" execute="flightbench/lateral-hold/enabled">
    <pure_gain name="flightbench/lateral-hold/aileron-cmd-norm">
      <input>flightbench/lateral-hold/next-aileron-cmd-norm</input>
      <gain>1</gain>
      <output>fcs/aileron-cmd-norm</output>
    </pure_gain>
    <pure_gain name="flightbench/lateral-hold/bank-term">
      <input>attitude/phi-rad</input>
      <gain>-flightbench/lateral-hold/k-phi</gain>
    </pure_gain>
    <pure_gain name="flightbench/lateral-hold/roll-rate-term">
      <input>velocities/p-rad_sec</input>
      <gain>-flightbench/lateral-hold/k-p</gain>
    </pure_gain>
    <summer name="flightbench/lateral-hold/next-aileron-cmd-norm">
      <input>flightbench/lateral-hold/bank-term</input>
      <input>flightbench/lateral-hold/roll-rate-term</input>
    </summer>
  </channel>

  <channel name="Elevator actuator" execute="flightbench/elevator-actuator/enabled">
    <actuator name="flightbench/elevator-actuator/pos-norm">
      <input>flightbench/elevator-actuator/cmd-norm</input>
      <lag>flightbench/elevator-actuator/lag-rad_sec</lag>
      <rate_limit>flightbench/elevator-actuator/rate-limit-norm_sec</rate_limit>
      <output>fcs/elevator-cmd-norm</output>
    </actuator>
  </channel>

</system>
