/* An FMI 2.0 co-simulation FMU in plain C: the pitch loop of viper_peer.c, named by the fmu
 * controller's convention (controllers/fmu.py). Its law, on the elevator around the command it
 * was initialised with (the trim): elevator = e0 + KA (x_alpha - ref_alpha) + KQ x_q.
 *
 * Value references: 0 x_alpha, 1 x_q, 2 ref_alpha, 3-6 u_prev_<input>, 7-10 u_<input>
 * (throttle, elevator, aileron, rudder). tests/test_cosim_fmu.py writes its
 * modelDescription.xml and builds it: gcc -shared -fPIC -ffp-contract=off -I FMPY/c-code.
 */
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define KA 0.5
#define KQ 0.2
#define N_VR 11

typedef struct { double v[N_VR]; double u0[4]; } Instance;

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String x[]) {
    (void)c; (void)on; (void)n; (void)x; return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    (void)name; (void)guid; (void)resources; (void)cb; (void)visible; (void)logging;
    if (type != fmi2CoSimulation) return NULL;
    return calloc(1, sizeof(Instance));
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stop_defined, fmi2Real stop) {
    (void)c; (void)tol_defined; (void)tol; (void)start; (void)stop_defined; (void)stop;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *m = c;
    memcpy(m->u0, m->v + 3, sizeof m->u0);  /* u_prev as initialised: the trim command */
    memcpy(m->v + 7, m->u0, sizeof m->u0);
    return fmi2OK;
}
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { memset(c, 0, sizeof(Instance)); return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Instance *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= N_VR) return fmi2Error;
        v[i] = m->v[vr[i]];
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real v[]) {
    Instance *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= 7) return fmi2Error;  /* only the inputs can be set */
        m->v[vr[i]] = v[i];
    }
    return fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set_prior) {
    (void)t; (void)h; (void)no_set_prior;
    Instance *m = c;
    memcpy(m->v + 7, m->u0, sizeof m->u0);
    m->v[8] = m->u0[1] + KA * (m->v[0] - m->v[2]) + KQ * m->v[1];
    return fmi2OK;
}

/* The rest of the FMI 2.0 API, which this FMU does not offer. */
#define UNSUPPORTED(...) { return fmi2Error; }
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Integer v[]) UNSUPPORTED()
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Boolean v[]) UNSUPPORTED()
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         fmi2String v[]) UNSUPPORTED()
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer v[]) UNSUPPORTED()
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Boolean v[]) UNSUPPORTED()
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String v[]) UNSUPPORTED()
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) UNSUPPORTED()
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) UNSUPPORTED()
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) UNSUPPORTED()
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) UNSUPPORTED()
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[],
                                 size_t n) UNSUPPORTED()
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                   fmi2FMUstate *s) UNSUPPORTED()
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                        size_t nu, const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real du[], fmi2Real dz[]) UNSUPPORTED()
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t n, const fmi2Integer order[],
                                       const fmi2Real v[]) UNSUPPORTED()
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t n, const fmi2Integer order[],
                                        fmi2Real v[]) UNSUPPORTED()
fmi2Status fmi2CancelStep(fmi2Component c) UNSUPPORTED()
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) UNSUPPORTED()
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) UNSUPPORTED()
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k,
                                fmi2Integer *v) UNSUPPORTED()
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k,
                                fmi2Boolean *v) UNSUPPORTED()
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k,
                               fmi2String *v) UNSUPPORTED()
