<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="3.0"
  modelName="BrachiationRobot"
  instantiationToken="{8c4e810f-3df3-4a00-8276-176fa3c9f003}"
  description="Underactuated three-link brachiation robot (two arms and a body, only the body joint actuated) hanging from a support line, with grasp and release of the line. Equations of motion derived from the Lagrangian (brachiation_cosim/equations.py); see de Oliveira and Lages, Linear Predictive Control of a Brachiation Robot."
  author="brachiation-cosim contributors"
  version="0.1.0"
  license="BSD-3-Clause"
  generationTool="brachiation-cosim (hand-written C99, equations generated with SymPy)"
  variableNamingConvention="flat">

  <ModelExchange
    modelIdentifier="BrachiationRobot"
    needsExecutionTool="false"
    canBeInstantiatedOnlyOncePerProcess="false"
    canGetAndSetFMUState="true"
    canSerializeFMUState="true"
    providesDirectionalDerivatives="true"
    providesAdjointDerivatives="true"
    providesPerElementDependencies="false"
    needsCompletedIntegratorStep="true"
    providesEvaluateDiscreteStates="false"/>

  <CoSimulation
    modelIdentifier="BrachiationRobot"
    needsExecutionTool="false"
    canBeInstantiatedOnlyOncePerProcess="false"
    canGetAndSetFMUState="true"
    canSerializeFMUState="true"
    providesDirectionalDerivatives="true"
    providesAdjointDerivatives="true"
    providesPerElementDependencies="false"
    providesEvaluateDiscreteStates="false"
    canHandleVariableCommunicationStepSize="true"
    maxOutputDerivativeOrder="1"
    providesIntermediateUpdate="false"
    mightReturnEarlyFromDoStep="true"
    canReturnEarlyAfterIntermediateUpdate="false"
    hasEventMode="true"/>

  <UnitDefinitions>
    <Unit name="1"/>
    <Unit name="J"><BaseUnit kg="1" m="2" s="-2"/></Unit>
    <Unit name="N.m"><BaseUnit kg="1" m="2" s="-2"/></Unit>
    <Unit name="N.m.s/rad"><BaseUnit kg="1" m="2" s="-1" rad="-1"/></Unit>
    <Unit name="kg"><BaseUnit kg="1"/></Unit>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>
    <Unit name="rad"><BaseUnit rad="1"/><DisplayUnit name="deg" factor="57.29577951308232"/></Unit>
    <Unit name="rad/s"><BaseUnit s="-1" rad="1"/><DisplayUnit name="deg/s" factor="57.29577951308232"/></Unit>
    <Unit name="rad/s2"><BaseUnit s="-2" rad="1"/><DisplayUnit name="deg/s2" factor="57.29577951308232"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
  </UnitDefinitions>

  <TypeDefinitions>
    <Float64Type name="Angle" quantity="Angle" unit="rad" displayUnit="deg"/>
    <Float64Type name="AngularVelocity" quantity="AngularVelocity" unit="rad/s" displayUnit="deg/s"/>
    <Float64Type name="AngularAcceleration" quantity="AngularAcceleration" unit="rad/s2" displayUnit="deg/s2"/>
    <Float64Type name="Mass" quantity="Mass" unit="kg" min="0"/>
    <Float64Type name="Length" quantity="Length" unit="m"/>
    <Float64Type name="Acceleration" quantity="Acceleration" unit="m/s2"/>
    <Float64Type name="RotationalDampingConstant" quantity="RotationalDampingConstant" unit="N.m.s/rad" min="0"/>
    <Float64Type name="Torque" quantity="Torque" unit="N.m"/>
    <Float64Type name="Energy" quantity="Energy" unit="J"/>
  </TypeDefinitions>

  <LogCategories>
    <Category name="logEvents" description="Grasps (time, new pivot, impact loss)"/>
    <Category name="logStatusWarning" description="Warnings (torque saturation, once per instance)"/>
    <Category name="logStatusError" description="Errors (bad input, calls in the wrong state, integration failures)"/>
  </LogCategories>

  <DefaultExperiment startTime="0" stopTime="3" tolerance="1e-08" stepSize="0.01"/>

  <ModelVariables>
    <!-- value references 0..10: parameters (fixed: set them before the end of initialization) -->
    <Float64 name="m1" valueReference="0" causality="parameter" variability="fixed" initial="exact" description="Mass of arm 1, the arm holding the line at t = 0 (paper: not given; project default)" declaredType="Mass" start="1.0"/>
    <Float64 name="m2" valueReference="1" causality="parameter" variability="fixed" initial="exact" description="Mass of the body (link 2) with its payload" declaredType="Mass" start="2.0"/>
    <Float64 name="m3" valueReference="2" causality="parameter" variability="fixed" initial="exact" description="Mass of arm 3, the free arm at t = 0" declaredType="Mass" start="1.0"/>
    <Float64 name="l" valueReference="3" causality="parameter" variability="fixed" initial="exact" description="Length of every link (uniform rods)" declaredType="Length" start="0.5" min="0"/>
    <Float64 name="g" valueReference="4" causality="parameter" variability="fixed" initial="exact" description="Gravitational acceleration (acting along -y)" declaredType="Acceleration" start="9.81" min="0"/>
    <Float64 name="fv1" valueReference="5" causality="parameter" variability="fixed" initial="exact" description="Viscous friction coefficient of joint 1 (the holding gripper's pivot joint)" declaredType="RotationalDampingConstant" start="0.01"/>
    <Float64 name="fv2" valueReference="6" causality="parameter" variability="fixed" initial="exact" description="Viscous friction coefficient of joint 2 (the actuated body joint)" declaredType="RotationalDampingConstant" start="0.01"/>
    <Float64 name="fv3" valueReference="7" causality="parameter" variability="fixed" initial="exact" description="Viscous friction coefficient of joint 3 (the free arm's joint)" declaredType="RotationalDampingConstant" start="0.01"/>
    <Float64 name="tau_max" valueReference="8" causality="parameter" variability="fixed" initial="exact" description="Torque limit of the motor at joint 2; u is saturated to +-tau_max" declaredType="Torque" start="30.0" min="0"/>
    <Float64 name="tolerance" valueReference="9" causality="parameter" variability="fixed" initial="exact" description="Relative and absolute local error tolerance of the internal Dormand-Prince 5(4) integrator (co-simulation), within [1e-14, 1e-2]" unit="1" start="1e-10" min="1e-14" max="0.01"/>
    <Float64 name="capture_tolerance" valueReference="10" causality="parameter" variability="fixed" initial="exact" description="Capture band: with grip true the free gripper closes when it comes up to y = -capture_tolerance (armed once it has been 2 capture_tolerance below the line)" declaredType="Length" start="0.001" min="0"/>
    <!-- value reference 11: input -->
    <Float64 name="u" valueReference="11" causality="input" variability="continuous" description="Torque commanded at joint 2 (the body joint), saturated to +-tau_max" declaredType="Torque" start="0.0"/>
    <!-- value references 12..17: continuous states (support frame: pivot at the origin, angles from +x, y up) -->
    <Float64 name="theta1" valueReference="12" causality="output" variability="continuous" initial="exact" description="Absolute angle of the holding arm (joint 1, passive) from the +x axis, in the current support frame" declaredType="Angle" start="-3.141592653589793"/>
    <Float64 name="theta2" valueReference="13" causality="output" variability="continuous" initial="exact" description="Angle of the body relative to the holding arm (joint 2, actuated)" declaredType="Angle" start="0.0"/>
    <Float64 name="theta3" valueReference="14" causality="output" variability="continuous" initial="exact" description="Angle of the free arm relative to the holding arm (joint 3, passive)" declaredType="Angle" start="0.0"/>
    <Float64 name="omega1" valueReference="15" causality="output" variability="continuous" initial="exact" description="Angular velocity of joint 1 (d theta1/dt)" declaredType="AngularVelocity" start="0.0"/>
    <Float64 name="omega2" valueReference="16" causality="output" variability="continuous" initial="exact" description="Angular velocity of joint 2 (d theta2/dt)" declaredType="AngularVelocity" start="0.0"/>
    <Float64 name="omega3" valueReference="17" causality="output" variability="continuous" initial="exact" description="Angular velocity of joint 3 (d theta3/dt)" declaredType="AngularVelocity" start="0.0"/>
    <!-- value references 18..23: state derivatives -->
    <Float64 name="der(theta1)" valueReference="18" causality="local" variability="continuous" description="Time derivative of theta1 (= omega1)" declaredType="AngularVelocity" derivative="12"/>
    <Float64 name="der(theta2)" valueReference="19" causality="local" variability="continuous" description="Time derivative of theta2 (= omega2)" declaredType="AngularVelocity" derivative="13"/>
    <Float64 name="der(theta3)" valueReference="20" causality="local" variability="continuous" description="Time derivative of theta3 (= omega3)" declaredType="AngularVelocity" derivative="14"/>
    <Float64 name="der(omega1)" valueReference="21" causality="local" variability="continuous" description="Angular acceleration of joint 1, from D(theta) theta_dd = P u_applied - H - G - F_v omega" declaredType="AngularAcceleration" derivative="15"/>
    <Float64 name="der(omega2)" valueReference="22" causality="local" variability="continuous" description="Angular acceleration of joint 2" declaredType="AngularAcceleration" derivative="16"/>
    <Float64 name="der(omega3)" valueReference="23" causality="local" variability="continuous" description="Angular acceleration of joint 3" declaredType="AngularAcceleration" derivative="17"/>
    <!-- value references 24..30: outputs (world frame: the support line is y = 0) -->
    <Float64 name="x_ee" valueReference="24" causality="output" variability="continuous" initial="calculated" description="World x of the free gripper (end of link 3)" declaredType="Length"/>
    <Float64 name="y_ee" valueReference="25" causality="output" variability="continuous" initial="calculated" description="World y of the free gripper (the support line is y = 0)" declaredType="Length"/>
    <Float64 name="energy" valueReference="26" causality="output" variability="continuous" initial="calculated" description="Kinetic plus potential energy, potential zero on the support line y = 0" declaredType="Energy"/>
    <Float64 name="u_applied" valueReference="27" causality="output" variability="continuous" initial="calculated" description="Torque applied at joint 2: u saturated to +-tau_max" declaredType="Torque"/>
    <Float64 name="x_pivot" valueReference="28" causality="output" variability="discrete" initial="calculated" description="World x of the holding gripper (the pivot; 0 until the first grasp)" declaredType="Length"/>
    <Float64 name="y_pivot" valueReference="29" causality="output" variability="discrete" initial="calculated" description="World y of the holding gripper (0, or -capture_tolerance after a grasp located at the capture height)" declaredType="Length"/>
    <Float64 name="impact_loss_J" valueReference="30" causality="output" variability="discrete" initial="calculated" description="Kinetic energy lost in all grasps so far (plastic impacts)" declaredType="Energy"/>
    <!-- value references 40..41: discrete Integer outputs -->
    <Int32 name="grasp_count" valueReference="40" causality="output" variability="discrete" initial="calculated" description="Number of grasps so far"/>
    <Int32 name="support_arm" valueReference="41" causality="output" variability="discrete" initial="calculated" description="Physical arm holding the line (1 or 3, numbering at t = 0); arm 1 of the equations is always the holding arm" min="1" max="3"/>
    <!-- value reference 50: discrete Boolean input -->
    <Boolean name="grip" valueReference="50" causality="input" variability="discrete" description="Gripper command: while true, the free gripper closes when it comes up to the line (a state event located inside the step)" start="false"/>
    <!-- value references 60..62: the independent variable and the event indicators (FMI 3.0) -->
    <Float64 name="time" valueReference="60" causality="independent" variability="continuous" description="Simulation time" unit="s"/>
    <Float64 name="z_capture" valueReference="61" causality="local" variability="continuous" description="Event indicator of the capture height, y_ee + capture_tolerance: with grip true and the capture armed, the gripper grasps on its upward zero crossing" declaredType="Length"/>
    <Float64 name="z_arm" valueReference="62" causality="local" variability="continuous" description="Event indicator of the arming, y_ee + 2 capture_tolerance: the capture is armed once it is below zero" declaredType="Length"/>
  </ModelVariables>

  <ModelStructure>
    <!-- Dependencies by value reference. tests/test_fmu3.py checks every dependency
         against the Jacobian the FMU computes (fmi3GetDirectionalDerivative). -->
    <Output valueReference="12" dependencies="12" dependenciesKind="constant"/>
    <Output valueReference="13" dependencies="13" dependenciesKind="constant"/>
    <Output valueReference="14" dependencies="14" dependenciesKind="constant"/>
    <Output valueReference="15" dependencies="15" dependenciesKind="constant"/>
    <Output valueReference="16" dependencies="16" dependenciesKind="constant"/>
    <Output valueReference="17" dependencies="17" dependenciesKind="constant"/>
    <Output valueReference="24" dependencies="12 14" dependenciesKind="dependent dependent"/>
    <Output valueReference="25" dependencies="12 14" dependenciesKind="dependent dependent"/>
    <Output valueReference="26" dependencies="12 13 14 15 16 17" dependenciesKind="dependent dependent dependent dependent dependent dependent"/>
    <Output valueReference="27" dependencies="11" dependenciesKind="dependent"/>
    <Output valueReference="28" dependencies=""/>
    <Output valueReference="29" dependencies=""/>
    <Output valueReference="30" dependencies=""/>
    <Output valueReference="40" dependencies=""/>
    <Output valueReference="41" dependencies=""/>
    <ContinuousStateDerivative valueReference="18" dependencies="15" dependenciesKind="constant"/>
    <ContinuousStateDerivative valueReference="19" dependencies="16" dependenciesKind="constant"/>
    <ContinuousStateDerivative valueReference="20" dependencies="17" dependenciesKind="constant"/>
    <ContinuousStateDerivative valueReference="21" dependencies="11 12 13 14 15 16 17" dependenciesKind="dependent dependent dependent dependent dependent dependent dependent"/>
    <ContinuousStateDerivative valueReference="22" dependencies="11 12 13 14 15 16 17" dependenciesKind="dependent dependent dependent dependent dependent dependent dependent"/>
    <ContinuousStateDerivative valueReference="23" dependencies="11 12 13 14 15 16 17" dependenciesKind="dependent dependent dependent dependent dependent dependent dependent"/>
    <!-- In Initialization Mode the knowns are also the parameters (initial="exact") -->
    <InitialUnknown valueReference="18" dependencies="15" dependenciesKind="constant"/>
    <InitialUnknown valueReference="19" dependencies="16" dependenciesKind="constant"/>
    <InitialUnknown valueReference="20" dependencies="17" dependenciesKind="constant"/>
    <InitialUnknown valueReference="21" dependencies="0 1 2 3 4 5 6 7 8 11 12 13 14 15 16 17"/>
    <InitialUnknown valueReference="22" dependencies="0 1 2 3 4 5 6 7 8 11 12 13 14 15 16 17"/>
    <InitialUnknown valueReference="23" dependencies="0 1 2 3 4 5 6 7 8 11 12 13 14 15 16 17"/>
    <InitialUnknown valueReference="24" dependencies="3 12 14"/>
    <InitialUnknown valueReference="25" dependencies="3 12 14"/>
    <InitialUnknown valueReference="26" dependencies="0 1 2 3 4 12 13 14 15 16 17"/>
    <InitialUnknown valueReference="27" dependencies="8 11"/>
    <InitialUnknown valueReference="28" dependencies=""/>
    <InitialUnknown valueReference="29" dependencies=""/>
    <InitialUnknown valueReference="30" dependencies=""/>
    <InitialUnknown valueReference="40" dependencies=""/>
    <InitialUnknown valueReference="41" dependencies=""/>
    <EventIndicator valueReference="61" dependencies="12 14" dependenciesKind="dependent dependent"/>
    <EventIndicator valueReference="62" dependencies="12 14" dependenciesKind="dependent dependent"/>
  </ModelStructure>
</fmiModelDescription>
