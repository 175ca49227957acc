/*
 * fmi2_program.c: the master's inner loop over FMI 2.0 calls, one C call per stage.
 *
 * The fmpy master (orchestrator/host: system.py, sides.py) loads, instantiates and initialises the FMUs with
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
 * orchestrator/host/program.py runs the same operations in Python where this cannot be compiled.
 *
 * The two sides of the timeline (src/tedhr_fmu/timeline.py) are a stage each, with the rule that
 * gives the stage its (t, h) pairs. The rule is defined once, in src/tedhr_fmu/schedule.py
 * (plant_exchange, control_exchange: the functions the flight's event table is made with, which
 * orchestrator/host/program.py's Python runner calls); these two functions are its C form, kept
 * here for speed: a function of the table's entries alone (the interval [t0, t1] or the instant t,
 * and what the previous call was given: the wind's time t_w is the previous interval's t0, t_prev
 * the previous instant), and tests/test_timing_rule.py proves the pairs they pass to the FMUs
 * equal to the table's columns on every kind of event:
 *
 *   tedhr_plant_advance(side, t0, t1)  the plant interval [t0, t1]: the wind stepped from where it
 *             is to t0 (sampled at t0 with the plant's p, v there, then held), the plant (t0, t1 - t0);
 *             the first interval keeps the wind's start outputs (the wind is at t0 already)
 *   tedhr_control_step(side, t)        the control instant t: sensors and reference from the previous
 *             instant to t (sensors from 0, their start time, at the first instant, where the
 *             reference keeps its start outputs), the controller (t, dt)
 *
 * Both are called by the master's sides (orchestrator/host/sides.py) one ctypes call per interval or
 * instant, and by the compiled timeline (tedhr_fmu.sides.fly_into) as C functions: one form of the
 * rule for both drivers.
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


/* A plant side: the first interval's stage, the others' stage, the wind FMU's time. */
typedef struct {
    const Op *first;
    size_t n_first;
    const Op *interval;
    size_t n_interval;
    double t_wind;
    int status;                     /* of the last call */
    int where[3];                   /* at a failure: the stage (0 first, 1 interval), then tedhr_run's where */
} PlantSide;

/* The plant interval [t0, t1] (the FMI status of tedhr_run). (t, h) slots: wind 0, plant 1. */
int tedhr_plant_advance(PlantSide *s, double t0, double t1)
{
    double th[4];
    int st;
    if (t0 > s->t_wind + 1e-12) {
        th[0] = s->t_wind;
        th[1] = t0 - s->t_wind;
        th[2] = t0;
        th[3] = t1 - t0;
        s->where[0] = 1;
        st = tedhr_run(s->interval, s->n_interval, th, s->where + 1);
        if (st <= fmi2Warning)
            s->t_wind = t0;
    } else {
        th[0] = 0.0;
        th[1] = 0.0;
        th[2] = t0;
        th[3] = t1 - t0;
        s->where[0] = 0;
        st = tedhr_run(s->first, s->n_first, th, s->where + 1);
    }
    s->status = st;
    return st;
}

/* A control side: the first instant's stage, the others' stage, the control period, the last instant. */
typedef struct {
    const Op *first;
    size_t n_first;
    const Op *control;
    size_t n_control;
    double dt;
    double t_prev;
    int started;                    /* 0 before the first instant of a flight */
    int status;                     /* of the last call */
    int where[3];                   /* at a failure: the stage (0 first, 1 control), then tedhr_run's where */
} ControlSide;

/* The control instant t. (t, h) slots: sensors 0, reference 1, controller 2. */
int tedhr_control_step(ControlSide *s, double t)
{
    double th[6];
    int st;
    double t_s = s->started ? s->t_prev : 0.0;
    th[0] = t_s;
    th[1] = t - t_s;
    th[4] = t;
    th[5] = s->dt;
    if (s->started) {
        th[2] = s->t_prev;
        th[3] = t - s->t_prev;
        s->where[0] = 1;
        st = tedhr_run(s->control, s->n_control, th, s->where + 1);
    } else {
        th[2] = 0.0;
        th[3] = 0.0;
        s->where[0] = 0;
        st = tedhr_run(s->first, s->n_first, th, s->where + 1);
    }
    if (st <= fmi2Warning) {
        s->t_prev = t;
        s->started = 1;
    }
    s->status = st;
    return st;
}
