<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="BrachiationRobot"
  guid="{8c4e810f-3df3-4a00-8276-176fa3c9f003}"
  description="Underactuated three-link brachiation robot (two arms and a body, only the body joint actuated) hanging from a support line, with grasp and release of the line. Equations of motion derived from the Lagrangian (brachiation_cosim/equations.py); see de Oliveira and Lages, Linear Predictive Control of a Brachiation Robot."
  author="brachiation-cosim contributors"
  version="0.1.0"
  license="BSD-3-Clause"
  generationTool="brachiation-cosim (hand-written C99, equations generated with SymPy)"
  variableNamingConvention="flat"
  numberOfEventIndicators="2">

  <ModelExchange
    modelIdentifier="BrachiationRobot"
    needsExecutionTool="false"
    completedIntegratorStepNotNeeded="false"
    canBeInstantiatedOnlyOncePerProcess="false"
    canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"
    providesDirectionalDerivative="true">
    <SourceFiles>
      <File name="fmi2_glue.c"/>
      <File name="glue_common.c"/>
      <File name="model.c"/>
      <File name="integrator.c"/>
      <File name="robot_equations.c"/>
      <File name="model_variables.c"/>
    </SourceFiles>
  </ModelExchange>

  <CoSimulation
    modelIdentifier="BrachiationRobot"
    needsExecutionTool="false"
    canHandleVariableCommunicationStepSize="true"
    canInterpolateInputs="false"
    maxOutputDerivativeOrder="1"
    canRunAsynchronuously="false"
    canBeInstantiatedOnlyOncePerProcess="false"
    canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"
    providesDirectionalDerivative="true">
    <SourceFiles>
      <File name="fmi2_glue.c"/>
      <File name="glue_common.c"/>
      <File name="model.c"/>
      <File name="integrator.c"/>
      <File name="robot_equations.c"/>
      <File name="model_variables.c"/>
    </SourceFiles>
  </CoSimulation>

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
  </UnitDefinitions>

  <TypeDefinitions>
    <SimpleType name="Angle"><Real quantity="Angle" unit="rad" displayUnit="deg"/></SimpleType>
    <SimpleType name="AngularVelocity"><Real quantity="AngularVelocity" unit="rad/s" displayUnit="deg/s"/></SimpleType>
    <SimpleType name="AngularAcceleration"><Real quantity="AngularAcceleration" unit="rad/s2" displayUnit="deg/s2"/></SimpleType>
    <SimpleType name="Mass"><Real quantity="Mass" unit="kg" min="0"/></SimpleType>
    <SimpleType name="Length"><Real quantity="Length" unit="m"/></SimpleType>
    <SimpleType name="Acceleration"><Real quantity="Acceleration" unit="m/s2"/></SimpleType>
    <SimpleType name="RotationalDampingConstant"><Real quantity="RotationalDampingConstant" unit="N.m.s/rad" min="0"/></SimpleType>
    <SimpleType name="Torque"><Real quantity="Torque" unit="N.m"/></SimpleType>
    <SimpleType name="Energy"><Real quantity="Energy" unit="J"/></SimpleType>
  </TypeDefinitions>

  <LogCategories>
    <Category name="logEvents" description="Grasps (time, new pivot, impact loss)"/>
    <Category name="logStatusWarning" description="Warnings (torque saturation, once per instance)"/>
    <Category name="logStatusError" description="Errors (bad input, calls in the wrong state, integration failures)"/>
  </LogCategories>

  <DefaultExperiment startTime="0" stopTime="3" tolerance="1e-08" stepSize="0.01"/>

  <ModelVariables>
    <!-- 1..11: parameters (fixed: set them before the end of initialization) -->
    <ScalarVariable name="m1" valueReference="0" causality="parameter" variability="fixed" initial="exact" description="Mass of arm 1, the arm holding the line at t = 0 (paper: not given; project default)">
      <Real declaredType="Mass" start="1.0"/>
    </ScalarVariable>
    <ScalarVariable name="m2" valueReference="1" causality="parameter" variability="fixed" initial="exact" description="Mass of the body (link 2) with its payload">
      <Real declaredType="Mass" start="2.0"/>
    </ScalarVariable>
    <ScalarVariable name="m3" valueReference="2" causality="parameter" variability="fixed" initial="exact" description="Mass of arm 3, the free arm at t = 0">
      <Real declaredType="Mass" start="1.0"/>
    </ScalarVariable>
    <ScalarVariable name="l" valueReference="3" causality="parameter" variability="fixed" initial="exact" description="Length of every link (uniform rods)">
      <Real declaredType="Length" start="0.5" min="0"/>
    </ScalarVariable>
    <ScalarVariable name="g" valueReference="4" causality="parameter" variability="fixed" initial="exact" description="Gravitational acceleration (acting along -y)">
      <Real declaredType="Acceleration" start="9.81" min="0"/>
    </ScalarVariable>
    <ScalarVariable name="fv1" valueReference="5" causality="parameter" variability="fixed" initial="exact" description="Viscous friction coefficient of joint 1 (the holding gripper's pivot joint)">
      <Real declaredType="RotationalDampingConstant" start="0.01"/>
    </ScalarVariable>
    <ScalarVariable name="fv2" valueReference="6" causality="parameter" variability="fixed" initial="exact" description="Viscous friction coefficient of joint 2 (the actuated body joint)">
      <Real declaredType="RotationalDampingConstant" start="0.01"/>
    </ScalarVariable>
    <ScalarVariable name="fv3" valueReference="7" causality="parameter" variability="fixed" initial="exact" description="Viscous friction coefficient of joint 3 (the free arm's joint)">
      <Real declaredType="RotationalDampingConstant" start="0.01"/>
    </ScalarVariable>
    <ScalarVariable name="tau_max" valueReference="8" causality="parameter" variability="fixed" initial="exact" description="Torque limit of the motor at joint 2; u is saturated to +-tau_max">
      <Real declaredType="Torque" start="30.0" min="0"/>
    </ScalarVariable>
    <ScalarVariable name="tolerance" valueReference="9" causality="parameter" variability="fixed" initial="exact" description="Relative and absolute local error tolerance of the internal Dormand-Prince 5(4) integrator (co-simulation), within [1e-14, 1e-2]">
      <Real unit="1" start="1e-10" min="1e-14" max="0.01"/>
    </ScalarVariable>
    <ScalarVariable name="capture_tolerance" valueReference="10" causality="parameter" variability="fixed" initial="exact" description="Capture band: with grip true the free gripper closes when it comes up to y = -capture_tolerance (armed once it has been 2 capture_tolerance below the line)">
      <Real declaredType="Length" start="0.001" min="0"/>
    </ScalarVariable>
    <!-- 12: input -->
    <ScalarVariable name="u" valueReference="11" causality="input" variability="continuous" description="Torque commanded at joint 2 (the body joint), saturated to +-tau_max">
      <Real declaredType="Torque" start="0.0"/>
    </ScalarVariable>
    <!-- 13..18: continuous states (support frame: pivot at the origin, angles from +x, y up) -->
    <ScalarVariable name="theta1" valueReference="12" causality="output" variability="continuous" initial="exact" description="Absolute angle of the holding arm (joint 1, passive) from the +x axis, in the current support frame">
      <Real declaredType="Angle" start="-3.141592653589793"/>
    </ScalarVariable>
    <ScalarVariable name="theta2" valueReference="13" causality="output" variability="continuous" initial="exact" description="Angle of the body relative to the holding arm (joint 2, actuated)">
      <Real declaredType="Angle" start="0.0"/>
    </ScalarVariable>
    <ScalarVariable name="theta3" valueReference="14" causality="output" variability="continuous" initial="exact" description="Angle of the free arm relative to the holding arm (joint 3, passive)">
      <Real declaredType="Angle" start="0.0"/>
    </ScalarVariable>
    <ScalarVariable name="omega1" valueReference="15" causality="output" variability="continuous" initial="exact" description="Angular velocity of joint 1 (d theta1/dt)">
      <Real declaredType="AngularVelocity" start="0.0"/>
    </ScalarVariable>
    <ScalarVariable name="omega2" valueReference="16" causality="output" variability="continuous" initial="exact" description="Angular velocity of joint 2 (d theta2/dt)">
      <Real declaredType="AngularVelocity" start="0.0"/>
    </ScalarVariable>
    <ScalarVariable name="omega3" valueReference="17" causality="output" variability="continuous" initial="exact" description="Angular velocity of joint 3 (d theta3/dt)">
      <Real declaredType="AngularVelocity" start="0.0"/>
    </ScalarVariable>
    <!-- 19..24: state derivatives -->
    <ScalarVariable name="der(theta1)" valueReference="18" causality="local" variability="continuous" description="Time derivative of theta1 (= omega1)">
      <Real declaredType="AngularVelocity" derivative="13"/>
    </ScalarVariable>
    <ScalarVariable name="der(theta2)" valueReference="19" causality="local" variability="continuous" description="Time derivative of theta2 (= omega2)">
      <Real declaredType="AngularVelocity" derivative="14"/>
    </ScalarVariable>
    <ScalarVariable name="der(theta3)" valueReference="20" causality="local" variability="continuous" description="Time derivative of theta3 (= omega3)">
      <Real declaredType="AngularVelocity" derivative="15"/>
    </ScalarVariable>
    <ScalarVariable name="der(omega1)" valueReference="21" causality="local" variability="continuous" description="Angular acceleration of joint 1, from D(theta) theta_dd = P u_applied - H - G - F_v omega">
      <Real declaredType="AngularAcceleration" derivative="16"/>
    </ScalarVariable>
    <ScalarVariable name="der(omega2)" valueReference="22" causality="local" variability="continuous" description="Angular acceleration of joint 2">
      <Real declaredType="AngularAcceleration" derivative="17"/>
    </ScalarVariable>
    <ScalarVariable name="der(omega3)" valueReference="23" causality="local" variability="continuous" description="Angular acceleration of joint 3">
      <Real declaredType="AngularAcceleration" derivative="18"/>
    </ScalarVariable>
    <!-- 25..31: outputs (world frame: the support line is y = 0) -->
    <ScalarVariable name="x_ee" valueReference="24" causality="output" variability="continuous" initial="calculated" description="World x of the free gripper (end of link 3)">
      <Real declaredType="Length"/>
    </ScalarVariable>
    <ScalarVariable name="y_ee" valueReference="25" causality="output" variability="continuous" initial="calculated" description="World y of the free gripper (the support line is y = 0)">
      <Real declaredType="Length"/>
    </ScalarVariable>
    <ScalarVariable name="energy" valueReference="26" causality="output" variability="continuous" initial="calculated" description="Kinetic plus potential energy, potential zero on the support line y = 0">
      <Real declaredType="Energy"/>
    </ScalarVariable>
    <ScalarVariable name="u_applied" valueReference="27" causality="output" variability="continuous" initial="calculated" description="Torque applied at joint 2: u saturated to +-tau_max">
      <Real declaredType="Torque"/>
    </ScalarVariable>
    <ScalarVariable name="x_pivot" valueReference="28" causality="output" variability="discrete" initial="calculated" description="World x of the holding gripper (the pivot; 0 until the first grasp)">
      <Real declaredType="Length"/>
    </ScalarVariable>
    <ScalarVariable name="y_pivot" valueReference="29" causality="output" variability="discrete" initial="calculated" description="World y of the holding gripper (0, or -capture_tolerance after a grasp located at the capture height)">
      <Real declaredType="Length"/>
    </ScalarVariable>
    <ScalarVariable name="impact_loss_J" valueReference="30" causality="output" variability="discrete" initial="calculated" description="Kinetic energy lost in all grasps so far (plastic impacts)">
      <Real declaredType="Energy"/>
    </ScalarVariable>
    <!-- 32..33: discrete Integer outputs -->
    <ScalarVariable name="grasp_count" valueReference="40" causality="output" variability="discrete" initial="calculated" description="Number of grasps so far">
      <Integer/>
    </ScalarVariable>
    <ScalarVariable name="support_arm" valueReference="41" causality="output" variability="discrete" initial="calculated" description="Physical arm holding the line (1 or 3, numbering at t = 0); arm 1 of the equations is always the holding arm">
      <Integer min="1" max="3"/>
    </ScalarVariable>
    <!-- 34: discrete Boolean input -->
    <ScalarVariable name="grip" valueReference="50" causality="input" variability="discrete" description="Gripper command: while true, the free gripper closes when it comes up to the line (a state event located inside the step)">
      <Boolean start="false"/>
    </ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <!-- Indices (1-based, ModelVariables order): 1 m1, 2 m2, 3 m3, 4 l, 5 g, 6 fv1, 7 fv2,
         8 fv3, 9 tau_max, 10 tolerance, 11 capture_tolerance, 12 u, 13 theta1, 14 theta2,
         15 theta3, 16 omega1, 17 omega2, 18 omega3, 19 der(theta1), 20 der(theta2),
         21 der(theta3), 22 der(omega1), 23 der(omega2), 24 der(omega3), 25 x_ee, 26 y_ee,
         27 energy, 28 u_applied, 29 x_pivot, 30 y_pivot, 31 impact_loss_J, 32 grasp_count,
         33 support_arm, 34 grip. tests/test_fmu_conformance.py checks every dependency against
         the Jacobian the FMU computes (fmi2GetDirectionalDerivative). -->
    <Outputs>
      <Unknown index="13" dependencies="13" dependenciesKind="constant"/>
      <Unknown index="14" dependencies="14" dependenciesKind="constant"/>
      <Unknown index="15" dependencies="15" dependenciesKind="constant"/>
      <Unknown index="16" dependencies="16" dependenciesKind="constant"/>
      <Unknown index="17" dependencies="17" dependenciesKind="constant"/>
      <Unknown index="18" dependencies="18" dependenciesKind="constant"/>
      <Unknown index="25" dependencies="13 15" dependenciesKind="dependent dependent"/>
      <Unknown index="26" dependencies="13 15" dependenciesKind="dependent dependent"/>
      <Unknown index="27" dependencies="13 14 15 16 17 18" dependenciesKind="dependent dependent dependent dependent dependent dependent"/>
      <Unknown index="28" dependencies="12" dependenciesKind="dependent"/>
      <Unknown index="29" dependencies=""/>
      <Unknown index="30" dependencies=""/>
      <Unknown index="31" dependencies=""/>
      <Unknown index="32" dependencies=""/>
      <Unknown index="33" dependencies=""/>
    </Outputs>
    <Derivatives>
      <Unknown index="19" dependencies="16" dependenciesKind="constant"/>
      <Unknown index="20" dependencies="17" dependenciesKind="constant"/>
      <Unknown index="21" dependencies="18" dependenciesKind="constant"/>
      <Unknown index="22" dependencies="12 13 14 15 16 17 18" dependenciesKind="dependent dependent dependent dependent dependent dependent dependent"/>
      <Unknown index="23" dependencies="12 13 14 15 16 17 18" dependenciesKind="dependent dependent dependent dependent dependent dependent dependent"/>
      <Unknown index="24" dependencies="12 13 14 15 16 17 18" dependenciesKind="dependent dependent dependent dependent dependent dependent dependent"/>
    </Derivatives>
    <!-- In Initialization Mode the knowns are also the parameters (initial="exact") -->
    <InitialUnknowns>
      <Unknown index="19" dependencies="16" dependenciesKind="constant"/>
      <Unknown index="20" dependencies="17" dependenciesKind="constant"/>
      <Unknown index="21" dependencies="18" dependenciesKind="constant"/>
      <Unknown index="22" dependencies="1 2 3 4 5 6 7 8 9 12 13 14 15 16 17 18"/>
      <Unknown index="23" dependencies="1 2 3 4 5 6 7 8 9 12 13 14 15 16 17 18"/>
      <Unknown index="24" dependencies="1 2 3 4 5 6 7 8 9 12 13 14 15 16 17 18"/>
      <Unknown index="25" dependencies="4 13 15"/>
      <Unknown index="26" dependencies="4 13 15"/>
      <Unknown index="27" dependencies="1 2 3 4 5 13 14 15 16 17 18"/>
      <Unknown index="28" dependencies="9 12"/>
      <Unknown index="29" dependencies=""/>
      <Unknown index="30" dependencies=""/>
      <Unknown index="31" dependencies=""/>
      <Unknown index="32" dependencies=""/>
      <Unknown index="33" dependencies=""/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
