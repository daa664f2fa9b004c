/* What the kernel files (prediction.c, mpc.c) share: the export macro and the model
 * parameters' order. */
#ifndef BRACHIATION_NATIVE_KERNELS_H
#define BRACHIATION_NATIVE_KERNELS_H

#include "robot_equations.h"

#if defined(__GNUC__)
/* Built with -fvisibility=hidden (like the FMU): only the bc_* entry points are exported, so
 * the generated brachiation_* functions inside cannot clash with the FMU's in the same
 * process. */
#define BC_EXPORT __attribute__((visibility("default")))
#else
#define BC_EXPORT
#endif

/* (m1, m2, m3, l, g, fv1, fv2, fv3), the order of RobotParameters.physical, filled by name so
 * that the Python side does not depend on the struct's layout. */
static inline void set_parameters(const double physical[8], BrachiationParameters *p) {
    p->m1 = physical[0];
    p->m2 = physical[1];
    p->m3 = physical[2];
    p->l = physical[3];
    p->g = physical[4];
    p->fv1 = physical[5];
    p->fv2 = physical[6];
    p->fv3 = physical[7];
}

#endif
