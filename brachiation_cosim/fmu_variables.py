"""The FMU's interface, the single source of its variables.

Every variable of ``BrachiationRobot.fmu`` — name, value reference, type, causality,
variability, initial, unit (declared type), start, range, description — and the model
structure (the dependencies of the outputs and derivatives) are written here once.
:mod:`brachiation_cosim.fmu_codegen` turns this table into ``fmu/modelDescription.xml`` and
the C files ``fmu/generated/model_variables.{c,h}`` (the value-reference enum, the start
values and ranges, the variable table the FMI glue looks names, types and causalities up in);
the committed copies are checked against a fresh generation by the test suite.

The Python side reads it too: the Modelica generator takes its interface from here
(:mod:`brachiation_cosim.modelica_codegen`), :mod:`brachiation_cosim.fmu` the model
identifier, and :data:`VALUE_REFERENCES` and :data:`REAL_OUTPUT_NAMES` give this build's names
and value references without reading an FMU. The co-simulation master reads the value
references from the FMU it loads (which may be another build), by the names of this table.

The FMI 3.0 FMU has the same variables and two kinds more that FMI 3.0 asks for:
:data:`TIME`, the independent variable, and :data:`EVENT_INDICATORS`, the event indicators
as variables (FMI 3.0's ModelStructure names an event indicator by value reference, FMI 2.0
only counts them).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "MODEL_IDENTIFIER",
    "MODEL_GUID",
    "NUMBER_OF_EVENT_INDICATORS",
    "SimpleType",
    "DECLARED_TYPES",
    "Variable",
    "Group",
    "GROUPS",
    "VARIABLES",
    "VALUE_REFERENCES",
    "REAL_OUTPUT_NAMES",
    "STATE_NAMES",
    "OUTPUT_DEPENDENCIES",
    "DERIVATIVE_DEPENDENCIES",
    "INITIAL_UNKNOWN_DEPENDENCIES",
    "TIME",
    "EVENT_INDICATORS",
    "EVENT_INDICATOR_DEPENDENCIES",
    "FMI3_VARIABLES",
    "variable",
    "unit_of",
]

#: The FMI model identifier: the binary's name and the prefix of the C sources' external names.
MODEL_IDENTIFIER = "BrachiationRobot"
#: The FMU's GUID (fmi2Instantiate refuses any other).
MODEL_GUID = "{8c4e810f-3df3-4a00-8276-176fa3c9f003}"
#: Event indicators: capture height and arming (``fmu/model.h``).
NUMBER_OF_EVENT_INDICATORS = 2


@dataclass(frozen=True)
class SimpleType:
    """A SimpleType of modelDescription.xml's TypeDefinitions (a Real with a quantity).

    Parameters
    ----------
    name : str
        The type's name (a variable's ``declared_type``), also its quantity.
    unit : str
        Its unit.
    display_unit : str or None
        The unit a tool shows (deg for rad).
    min_value : str or None
        The type's ``min`` attribute.
    """

    name: str
    unit: str
    display_unit: str | None = None
    min_value: str | None = None


#: The declared types, in modelDescription.xml's order: name -> type.
DECLARED_TYPES: dict[str, SimpleType] = {
    t.name: t
    for t in (
        SimpleType("Angle", "rad", display_unit="deg"),
        SimpleType("AngularVelocity", "rad/s", display_unit="deg/s"),
        SimpleType("AngularAcceleration", "rad/s2", display_unit="deg/s2"),
        SimpleType("Mass", "kg", min_value="0"),
        SimpleType("Length", "m"),
        SimpleType("Acceleration", "m/s2"),
        SimpleType("RotationalDampingConstant", "N.m.s/rad", min_value="0"),
        SimpleType("Torque", "N.m"),
        SimpleType("Energy", "J"),
    )
}


@dataclass(frozen=True)
class Variable:
    """One ScalarVariable of the FMU.

    Parameters
    ----------
    name : str
        The variable's name (a contract: importers, the Modelica model and users rely on it).
    vr : int
        Value reference, unique across all types.
    type : str
        ``"Real"``, ``"Integer"`` or ``"Boolean"``.
    causality : str
        FMI 2.0 causality: ``"parameter"``, ``"input"``, ``"output"`` or ``"local"``.
    variability : str
        FMI 2.0 variability: ``"fixed"``, ``"discrete"`` or ``"continuous"``.
    description : str
        One-line description.
    initial : str or None
        FMI 2.0 initial: ``"exact"``, ``"calculated"`` or ``None`` (not written).
    declared_type : str or None
        A SimpleType of :data:`DECLARED_TYPES` (gives quantity and unit).
    unit : str or None
        Unit of a Real without a declared type.
    start : str or None
        Start value as written in modelDescription.xml (``None``: no start).
    min_value, max_value : str or None
        The variable's own ``min`` and ``max`` attributes.
    derivative_of : str or None
        Name of the state this variable is the time derivative of.
    c_name : str or None
        The C enumerator's suffix (``VR_<c_name>``); default: the name in upper case, with
        ``der(x)`` as ``DER_X``.
    """

    name: str
    vr: int
    type: str
    causality: str
    variability: str
    description: str
    initial: str | None = None
    declared_type: str | None = None
    unit: str | None = None
    start: str | None = None
    min_value: str | None = None
    max_value: str | None = None
    derivative_of: str | None = None
    c_name: str | None = None

    @property
    def enumerator(self) -> str:
        """The C enumerator of the value reference, e.g. ``VR_DER_THETA1``."""
        if self.c_name:
            return f"VR_{self.c_name}"
        name = self.name
        if name.startswith("der(") and name.endswith(")"):
            name = "der_" + name[4:-1]
        return "VR_" + name.upper()

    @property
    def settable(self) -> bool:
        """True if fmi2Set* may write it (a parameter, an input, or ``initial="exact"``)."""
        return self.causality in ("parameter", "input") or self.initial == "exact"


@dataclass(frozen=True)
class Group:
    """Consecutive variables under one comment of modelDescription.xml."""

    comment: str
    variables: tuple[Variable, ...]


def _parameter(
    name: str,
    vr: int,
    declared_type: str | None,
    start: str,
    description: str,
    *,
    unit: str | None = None,
    min_value: str | None = None,
    max_value: str | None = None,
) -> Variable:
    return Variable(
        name,
        vr,
        "Real",
        "parameter",
        "fixed",
        description,
        initial="exact",
        declared_type=declared_type,
        unit=unit,
        start=start,
        min_value=min_value,
        max_value=max_value,
    )


def _state(name: str, vr: int, declared_type: str, start: str, description: str) -> Variable:
    return Variable(
        name,
        vr,
        "Real",
        "output",
        "continuous",
        description,
        initial="exact",
        declared_type=declared_type,
        start=start,
    )


def _derivative(name: str, vr: int, declared_type: str, description: str) -> Variable:
    return Variable(
        f"der({name})",
        vr,
        "Real",
        "local",
        "continuous",
        description,
        declared_type=declared_type,
        derivative_of=name,
    )


def _output(
    name: str, vr: int, variability: str, declared_type: str, description: str, **kw: str
) -> Variable:
    return Variable(
        name,
        vr,
        "Real",
        "output",
        variability,
        description,
        initial="calculated",
        declared_type=declared_type,
        **kw,
    )


#: The variables in modelDescription.xml's order, under their comments.
GROUPS: tuple[Group, ...] = (
    Group(
        "parameters (fixed: set them before the end of initialization)",
        (
            _parameter(
                "m1",
                0,
                "Mass",
                "1.0",
                "Mass of arm 1, the arm holding the line at t = 0 (paper: not given; project "
                "default)",
            ),
            _parameter("m2", 1, "Mass", "2.0", "Mass of the body (link 2) with its payload"),
            _parameter("m3", 2, "Mass", "1.0", "Mass of arm 3, the free arm at t = 0"),
            _parameter(
                "l", 3, "Length", "0.5", "Length of every link (uniform rods)", min_value="0"
            ),
            _parameter(
                "g",
                4,
                "Acceleration",
                "9.81",
                "Gravitational acceleration (acting along -y)",
                min_value="0",
            ),
            _parameter(
                "fv1",
                5,
                "RotationalDampingConstant",
                "0.01",
                "Viscous friction coefficient of joint 1 (the holding gripper's pivot joint)",
            ),
            _parameter(
                "fv2",
                6,
                "RotationalDampingConstant",
                "0.01",
                "Viscous friction coefficient of joint 2 (the actuated body joint)",
            ),
            _parameter(
                "fv3",
                7,
                "RotationalDampingConstant",
                "0.01",
                "Viscous friction coefficient of joint 3 (the free arm's joint)",
            ),
            _parameter(
                "tau_max",
                8,
                "Torque",
                "30.0",
                "Torque limit of the motor at joint 2; u is saturated to +-tau_max",
                min_value="0",
            ),
            _parameter(
                "tolerance",
                9,
                None,
                "1e-10",
                "Relative and absolute local error tolerance of the internal Dormand-Prince "
                "5(4) integrator (co-simulation), within [1e-14, 1e-2]",
                unit="1",
                min_value="1e-14",
                max_value="0.01",
            ),
            _parameter(
                "capture_tolerance",
                10,
                "Length",
                "0.001",
                "Capture band: with grip true the free gripper closes when it comes up to "
                "y = -capture_tolerance (armed once it has been 2 capture_tolerance below the "
                "line)",
                min_value="0",
            ),
        ),
    ),
    Group(
        "input",
        (
            Variable(
                "u",
                11,
                "Real",
                "input",
                "continuous",
                "Torque commanded at joint 2 (the body joint), saturated to +-tau_max",
                declared_type="Torque",
                start="0.0",
            ),
        ),
    ),
    Group(
        "continuous states (support frame: pivot at the origin, angles from +x, y up)",
        (
            _state(
                "theta1",
                12,
                "Angle",
                "-3.141592653589793",
                "Absolute angle of the holding arm (joint 1, passive) from the +x axis, in the "
                "current support frame",
            ),
            _state(
                "theta2",
                13,
                "Angle",
                "0.0",
                "Angle of the body relative to the holding arm (joint 2, actuated)",
            ),
            _state(
                "theta3",
                14,
                "Angle",
                "0.0",
                "Angle of the free arm relative to the holding arm (joint 3, passive)",
            ),
            _state(
                "omega1",
                15,
                "AngularVelocity",
                "0.0",
                "Angular velocity of joint 1 (d theta1/dt)",
            ),
            _state(
                "omega2",
                16,
                "AngularVelocity",
                "0.0",
                "Angular velocity of joint 2 (d theta2/dt)",
            ),
            _state(
                "omega3",
                17,
                "AngularVelocity",
                "0.0",
                "Angular velocity of joint 3 (d theta3/dt)",
            ),
        ),
    ),
    Group(
        "state derivatives",
        (
            _derivative("theta1", 18, "AngularVelocity", "Time derivative of theta1 (= omega1)"),
            _derivative("theta2", 19, "AngularVelocity", "Time derivative of theta2 (= omega2)"),
            _derivative("theta3", 20, "AngularVelocity", "Time derivative of theta3 (= omega3)"),
            _derivative(
                "omega1",
                21,
                "AngularAcceleration",
                "Angular acceleration of joint 1, from D(theta) theta_dd = P u_applied - H - G "
                "- F_v omega",
            ),
            _derivative("omega2", 22, "AngularAcceleration", "Angular acceleration of joint 2"),
            _derivative("omega3", 23, "AngularAcceleration", "Angular acceleration of joint 3"),
        ),
    ),
    Group(
        "outputs (world frame: the support line is y = 0)",
        (
            _output(
                "x_ee", 24, "continuous", "Length", "World x of the free gripper (end of link 3)"
            ),
            _output(
                "y_ee",
                25,
                "continuous",
                "Length",
                "World y of the free gripper (the support line is y = 0)",
            ),
            _output(
                "energy",
                26,
                "continuous",
                "Energy",
                "Kinetic plus potential energy, potential zero on the support line y = 0",
            ),
            _output(
                "u_applied",
                27,
                "continuous",
                "Torque",
                "Torque applied at joint 2: u saturated to +-tau_max",
            ),
            _output(
                "x_pivot",
                28,
                "discrete",
                "Length",
                "World x of the holding gripper (the pivot; 0 until the first grasp)",
            ),
            _output(
                "y_pivot",
                29,
                "discrete",
                "Length",
                "World y of the holding gripper (0, or -capture_tolerance after a grasp located "
                "at the capture height)",
            ),
            _output(
                "impact_loss_J",
                30,
                "discrete",
                "Energy",
                "Kinetic energy lost in all grasps so far (plastic impacts)",
                c_name="IMPACT_LOSS",
            ),
        ),
    ),
    Group(
        "discrete Integer outputs",
        (
            Variable(
                "grasp_count",
                40,
                "Integer",
                "output",
                "discrete",
                "Number of grasps so far",
                initial="calculated",
            ),
            Variable(
                "support_arm",
                41,
                "Integer",
                "output",
                "discrete",
                "Physical arm holding the line (1 or 3, numbering at t = 0); arm 1 of the "
                "equations is always the holding arm",
                initial="calculated",
                min_value="1",
                max_value="3",
            ),
        ),
    ),
    Group(
        "discrete Boolean input",
        (
            Variable(
                "grip",
                50,
                "Boolean",
                "input",
                "discrete",
                "Gripper command: while true, the free gripper closes when it comes up to the "
                "line (a state event located inside the step)",
                start="false",
            ),
        ),
    ),
)

#: All variables in modelDescription.xml's order (index i + 1 is ModelStructure's index).
VARIABLES: tuple[Variable, ...] = tuple(v for group in GROUPS for v in group.variables)

#: Name -> value reference.
VALUE_REFERENCES: dict[str, int] = {v.name: v.vr for v in VARIABLES}

#: The Real outputs (states and calculated outputs), in table order.
REAL_OUTPUT_NAMES: tuple[str, ...] = tuple(
    v.name for v in VARIABLES if v.type == "Real" and v.causality == "output"
)

#: The state's components, in order: the joint angles theta1..3 (rad), then their rates
#: omega1..3 (rad/s); :mod:`brachiation_cosim.model` and the co-simulation use this order.
STATE_NAMES: tuple[str, ...] = ("theta1", "theta2", "theta3", "omega1", "omega2", "omega3")
_PHYSICAL = ("m1", "m2", "m3", "l", "g", "fv1", "fv2", "fv3")

#: ModelStructure/Outputs: output -> (dependencies, dependenciesKind; None: kind not given).
OUTPUT_DEPENDENCIES: dict[str, tuple[tuple[str, ...], str | None]] = {
    **{name: ((name,), "constant") for name in STATE_NAMES},
    "x_ee": (("theta1", "theta3"), "dependent"),
    "y_ee": (("theta1", "theta3"), "dependent"),
    "energy": (STATE_NAMES, "dependent"),
    "u_applied": (("u",), "dependent"),
    "x_pivot": ((), None),
    "y_pivot": ((), None),
    "impact_loss_J": ((), None),
    "grasp_count": ((), None),
    "support_arm": ((), None),
}

#: ModelStructure/Derivatives, in the same form.
DERIVATIVE_DEPENDENCIES: dict[str, tuple[tuple[str, ...], str | None]] = {
    "der(theta1)": (("omega1",), "constant"),
    "der(theta2)": (("omega2",), "constant"),
    "der(theta3)": (("omega3",), "constant"),
    **{f"der({w})": (("u", *STATE_NAMES), "dependent") for w in ("omega1", "omega2", "omega3")},
}

#: ModelStructure/InitialUnknowns: in Initialization Mode the parameters are knowns too.
INITIAL_UNKNOWN_DEPENDENCIES: dict[str, tuple[tuple[str, ...], str | None]] = {
    "der(theta1)": (("omega1",), "constant"),
    "der(theta2)": (("omega2",), "constant"),
    "der(theta3)": (("omega3",), "constant"),
    **{
        f"der({w})": ((*_PHYSICAL, "tau_max", "u", *STATE_NAMES), None)
        for w in ("omega1", "omega2", "omega3")
    },
    "x_ee": (("l", "theta1", "theta3"), None),
    "y_ee": (("l", "theta1", "theta3"), None),
    "energy": (("m1", "m2", "m3", "l", "g", *STATE_NAMES), None),
    "u_applied": (("tau_max", "u"), None),
    "x_pivot": ((), None),
    "y_pivot": ((), None),
    "impact_loss_J": ((), None),
    "grasp_count": ((), None),
    "support_arm": ((), None),
}

#: FMI 3.0 only: the independent variable, the FMU's time (FMI 3.0 asks for exactly one).
TIME = Variable(
    "time", 60, "Real", "independent", "continuous", "Simulation time", unit="s"
)

#: FMI 3.0 only: the event indicators as variables, in the order of fmi3GetEventIndicators
#: (consecutive value references; ``fmu/model.h``'s z[0] and z[1]).
EVENT_INDICATORS: tuple[Variable, ...] = (
    Variable(
        "z_capture",
        61,
        "Real",
        "local",
        "continuous",
        "Event indicator of the capture height, y_ee + capture_tolerance: with grip true and "
        "the capture armed, the gripper grasps on its upward zero crossing",
        declared_type="Length",
    ),
    Variable(
        "z_arm",
        62,
        "Real",
        "local",
        "continuous",
        "Event indicator of the arming, y_ee + 2 capture_tolerance: the capture is armed once "
        "it is below zero",
        declared_type="Length",
    ),
)

#: ModelStructure/EventIndicator (FMI 3.0), in the form of :data:`OUTPUT_DEPENDENCIES`.
EVENT_INDICATOR_DEPENDENCIES: dict[str, tuple[tuple[str, ...], str | None]] = {
    v.name: (("theta1", "theta3"), "dependent") for v in EVENT_INDICATORS
}

#: The FMI 3.0 FMU's variables: those of FMI 2.0, then the independent variable and the
#: event indicators.
FMI3_VARIABLES: tuple[Variable, ...] = (*VARIABLES, TIME, *EVENT_INDICATORS)

if len(EVENT_INDICATORS) != NUMBER_OF_EVENT_INDICATORS or any(  # pragma: no cover
    v.vr != EVENT_INDICATORS[0].vr + i for i, v in enumerate(EVENT_INDICATORS)
):
    raise AssertionError("EVENT_INDICATORS: one per indicator, consecutive value references")


def variable(name: str) -> Variable:
    """The variable called ``name``.

    Parameters
    ----------
    name : str
        A variable name of the FMU.

    Returns
    -------
    Variable
        Its entry in :data:`VARIABLES`.

    Raises
    ------
    KeyError
        If the FMU has no such variable.
    """
    for v in VARIABLES:
        if v.name == name:
            return v
    raise KeyError(name)


def unit_of(v: Variable) -> str | None:
    """The unit of a Real: its own, else its declared type's (``None`` for other types).

    Parameters
    ----------
    v : Variable
        An entry of :data:`VARIABLES`.

    Returns
    -------
    str or None
        The unit string, e.g. ``"N.m"``.
    """
    if v.unit is not None:
        return v.unit
    return DECLARED_TYPES[v.declared_type].unit if v.declared_type else None
