/*
 * fmi2_program.c: the master's inner loop over FMI 2.0 calls, one C call per stage.
 *
 * The fmpy master (orchestrator/master.py) loads, instantiates and initialises the FMUs with
 * fmpy. Per co-simulation stage (a plant interval: wind then plant; a control instant:
 * sensors, reference, controller) it would make up to nine fmi2SetReal/fmi2DoStep/fmi2GetReal
 * calls through ctypes and copy the values between them in Python. This library runs such a
 * stage as a list of operations in C, so the stage costs one ctypes call:
 *
 *   EXCHANGE  fmi2SetReal(vin, in) unless nin = 0, fmi2DoStep(t, h), fmi2GetReal(vout, out)
 *             unless nout = 0; t, h = th[2 slot], th[2 slot + 1]
 *   GET       fmi2GetReal(vout, out)
 *   COPY      out[0 .. n) = in[0 .. n): an output buffer wired to an input buffer (SSP connection)
 *
 * It calls the FMU's own exported functions through the pointers the master passes, so it works
 * for any FMI 2.0 co-simulation FMU, not only ours. Nothing here knows of Python or of TedHR.
 * orchestrator/program.py runs the same operations in Python where this cannot be compiled.
 */
#include <stddef.h>
#include <string.h>

#include "fmi2Functions.h"

enum { EXCHANGE = 0, GET = 1, COPY = 2 };

typedef struct {
    int kind;
    int slot;                       /* EXCHANGE: index of (t, h) in th[] */
    fmi2Component comp;
    fmi2SetRealTYPE *set_real;
    fmi2DoStepTYPE *do_step;
    fmi2GetRealTYPE *get_real;
    const fmi2ValueReference *vin;  /* COPY: unused */
    size_t nin;                     /* COPY: number of values */
    const fmi2Real *in;             /* COPY: source */
    const fmi2ValueReference *vout;
    size_t nout;
    fmi2Real *out;                  /* COPY: destination */
} Op;

/* Run ops[0 .. n). Returns the worst status (fmi2OK or fmi2Warning) or, at the first status above
 * fmi2Warning, stops and returns it with where[0] = the operation's index and where[1] = the call
 * that failed: 0 fmi2SetReal, 1 fmi2DoStep, 2 fmi2GetReal. */
int tedhr_run(const Op *ops, size_t n, const double *th, int *where)
{
    int worst = fmi2OK;
    for (size_t i = 0; i < n; i++) {
        const Op *op = &ops[i];
        int st = fmi2OK, call = 0;
        if (op->kind == COPY) {
            memcpy(op->out, op->in, op->nin * sizeof(fmi2Real));
            continue;
        }
        if (op->kind == EXCHANGE) {
            if (op->nin > 0)
                st = op->set_real(op->comp, op->vin, op->nin, op->in);
            if (st <= fmi2Warning) {
                int s = op->do_step(op->comp, th[2 * op->slot], th[2 * op->slot + 1], fmi2True);
                call = 1;
                st = s > st ? s : st;
            }
        }
        if (st <= fmi2Warning && op->nout > 0) {
            int s = op->get_real(op->comp, op->vout, op->nout, op->out);
            call = 2;
            st = s > st ? s : st;
        }
        if (st > fmi2Warning) {
            where[0] = (int)i;
            where[1] = call;
            return st;
        }
        worst = st > worst ? st : worst;
    }
    return worst;
}
