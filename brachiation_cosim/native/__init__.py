"""Compiled C kernels of the controller's and the planner's numpy hot spots, loaded with ctypes.

The tuned controller, the swing planner and the grasp-window controller call numpy on arrays
of a few elements, many times per sample: their time goes into call overhead, not arithmetic.
The kernels compute the same results in C (``prediction.c`` and ``mpc.c`` next to this file,
sharing ``kernels.h``, on top of the generated equations ``fmu/generated/robot_equations.{c,h}``)
and the numpy code stays as the reference. Two modules, one job each:

* :mod:`.loader`: building the shared library on first use, loading it, the ctypes
  declarations of its entry points, and the :func:`accelerated` switch between a kernel and
  the numpy code;
* :mod:`.kernels`: each kernel's Python side, its argument checks and its call.

Everything public is here, as ``native.<name>``.
"""

from .kernels import (
    CondensedQP,
    QPSample,
    SwingStepQP,
    closed_loop_sensitivities,
    condensed_qp,
    condensed_solution,
    gripper_output_map,
    joint_through_grasp,
    joint_update,
    lqr_recursion,
    prediction_model,
    rk4_step_per_parameters,
    rk4_step_with_jacobians,
    rollout_with_feedback,
    rollout_with_jacobians,
    swing_step_qp,
    through_grasp,
    through_grasp_many,
)
from .loader import (
    COMPILE_FLAGS,
    DISABLE_VARIABLE,
    accelerated,
    available,
    enabled,
    library_path,
    unavailable_reason,
)

__all__ = [
    "COMPILE_FLAGS",
    "DISABLE_VARIABLE",
    "accelerated",
    "enabled",
    "available",
    "unavailable_reason",
    "library_path",
    "prediction_model",
    "rk4_step_with_jacobians",
    "rk4_step_per_parameters",
    "rollout_with_feedback",
    "CondensedQP",
    "condensed_qp",
    "condensed_solution",
    "QPSample",
    "SwingStepQP",
    "gripper_output_map",
    "lqr_recursion",
    "closed_loop_sensitivities",
    "rollout_with_jacobians",
    "swing_step_qp",
    "joint_update",
    "joint_through_grasp",
    "through_grasp",
    "through_grasp_many",
]
