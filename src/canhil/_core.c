/* canhil._core: the inner loops that Python runs too slowly, and nothing else.
 *
 * - CAN frame bits: the arbitration key, CRC-15, bit stuffing and the exact length of a classical frame.
 *   No library counts bits on the wire; the engine needs the exact length of every frame it arbitrates.
 * - The single-track plant's RK4 step with its steering actuator and tyre models: the vehicle ECU takes
 *   an RK4 step every emulated millisecond and at every bus event in between.
 *
 * Each algorithm exists only here; the Python modules (canhil.bus.frame, canhil.vehicle.tyre,
 * canhil.vehicle.plant) validate input and call in. The floating-point expressions keep the operation order
 * of the Python they replaced, and the build disables contraction into fused multiply-adds
 * (-ffp-contract=off), so results are the same bits as Python's float arithmetic and libm calls.
 */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

/* ---------------------------------------------------------------------------------------------------------
 * CAN frame bits
 */

#define CRC15_POLY 0x4599u
#define MAX_UNSTUFFED (39 + 64 + 15) /* extended header, 8 data bytes, CRC sequence */
#define MAX_STUFFED (MAX_UNSTUFFED + (MAX_UNSTUFFED - 1) / 4)
/* CRC delimiter, ACK slot (acknowledged: dominant), ACK delimiter, EOF 7, intermission 3: never stuffed */
static const char TAIL[] = "1011111111111";
#define TAIL_BITS ((int)sizeof(TAIL) - 1)

typedef struct {
    uint8_t bit[MAX_UNSTUFFED];
    int n;
} bits_t;

static void push(bits_t *b, uint32_t value, int width) {
    for (int i = width - 1; i >= 0; i--)
        b->bit[b->n++] = (value >> i) & 1u;
}

/* CRC-15 (CAN), one bit at a time: x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1, register from 0. */
static uint32_t crc15_step(uint32_t crc, uint32_t bit) {
    uint32_t next = bit ^ (crc >> 14);
    crc = (crc << 1) & 0x7FFFu;
    return next ? crc ^ CRC15_POLY : crc;
}

static uint32_t crc15(const uint8_t *bits, int n) {
    uint32_t crc = 0;
    for (int i = 0; i < n; i++)
        crc = crc15_step(crc, bits[i]);
    return crc;
}

/* Stuff bits into `out` (may be NULL) and return the stuffed length: after five equal bits a complementary
 * bit is inserted, and the inserted bit starts the next run. */
static int stuff(const uint8_t *bits, int n, char *out) {
    int len = 0, run = 0;
    int run_bit = -1;
    for (int i = 0; i < n; i++) {
        int bit = bits[i];
        if (out)
            out[len] = (char)('0' + bit);
        len++;
        run = bit == run_bit ? run + 1 : 1;
        run_bit = bit;
        if (run == 5) {
            if (out)
                out[len] = (char)('0' + (1 - bit));
            len++;
            run_bit = 1 - bit;
            run = 1;
        }
    }
    return len;
}

/* Arbitration bits as one integer, aligned so 11-bit and 29-bit frames compare correctly (smaller wins):
 * base ID (11) | RTR or SRR (1) | IDE (1) | ID extension (18) | RTR of an extended frame (1). */
static uint32_t arbitration_key(uint32_t can_id, int extended, int remote) {
    if (extended)
        return (can_id >> 18) << 21 | 3u << 19 | (can_id & 0x3FFFFu) << 1 | (uint32_t)remote;
    return can_id << 21 | (uint32_t)remote << 20;
}

typedef struct {
    uint32_t can_id;
    int extended, remote, dlc;
    const uint8_t *data;
    Py_ssize_t n;
    PyObject *data_obj; /* a new reference to the bytes object */
} frame_t;

static PyObject *STR_CAN_ID, *STR_EXTENDED, *STR_REMOTE, *STR_DLC, *STR_DATA;

/* Read a Frame's fields (already validated by Frame itself; checked again here only so that no input can
 * make this code read out of bounds). */
static int read_frame(PyObject *frame, frame_t *f) {
    PyObject *v;
    unsigned long can_id;
    long dlc;
    int extended, remote;

    if (!(v = PyObject_GetAttr(frame, STR_CAN_ID)))
        return -1;
    can_id = PyLong_AsUnsignedLong(v);
    Py_DECREF(v);
    if (can_id == (unsigned long)-1 && PyErr_Occurred())
        return -1;
    if (!(v = PyObject_GetAttr(frame, STR_EXTENDED)))
        return -1;
    extended = PyObject_IsTrue(v);
    Py_DECREF(v);
    if (!(v = PyObject_GetAttr(frame, STR_REMOTE)))
        return -1;
    remote = PyObject_IsTrue(v);
    Py_DECREF(v);
    if (!(v = PyObject_GetAttr(frame, STR_DLC)))
        return -1;
    dlc = PyLong_AsLong(v);
    Py_DECREF(v);
    if (extended < 0 || remote < 0 || (dlc == -1 && PyErr_Occurred()))
        return -1;
    if (!(v = PyObject_GetAttr(frame, STR_DATA)))
        return -1;
    if (!PyBytes_Check(v)) {
        Py_DECREF(v);
        PyErr_SetString(PyExc_TypeError, "frame data must be bytes");
        return -1;
    }
    f->n = remote ? 0 : PyBytes_GET_SIZE(v);
    if (can_id > (extended ? 0x1FFFFFFFul : 0x7FFul) || dlc < 0 || dlc > 15 || f->n > 8) {
        Py_DECREF(v);
        PyErr_SetString(PyExc_ValueError, "not a classical CAN frame (identifier, DLC or length out of range)");
        return -1;
    }
    f->can_id = (uint32_t)can_id;
    f->extended = extended;
    f->remote = remote;
    f->dlc = (int)dlc;
    f->data = (const uint8_t *)PyBytes_AS_STRING(v);
    f->data_obj = v;
    return 0;
}

/* SOF .. CRC sequence without stuff bits. */
static void unstuffed(const frame_t *f, bits_t *b) {
    b->n = 0;
    push(b, 0, 1); /* SOF */
    if (f->extended) {
        push(b, f->can_id >> 18, 11);
        push(b, 3, 2); /* SRR, IDE: recessive */
        push(b, f->can_id & 0x3FFFFu, 18);
        push(b, (uint32_t)f->remote, 1);
        push(b, 0, 2); /* r1, r0 */
    } else {
        push(b, f->can_id, 11);
        push(b, (uint32_t)f->remote, 1);
        push(b, 0, 2); /* IDE, r0 */
    }
    push(b, (uint32_t)f->dlc, 4);
    for (Py_ssize_t i = 0; i < f->n; i++)
        push(b, f->data[i], 8);
    push(b, crc15(b->bit, b->n), 15);
}

static PyObject *py_frame_bits(PyObject *self, PyObject *frame) {
    frame_t f;
    bits_t b;
    if (read_frame(frame, &f) < 0)
        return NULL;
    unstuffed(&f, &b);
    Py_DECREF(f.data_obj);
    long bits = stuff(b.bit, b.n, NULL) + TAIL_BITS;
    return Py_BuildValue("(lk)", bits, (unsigned long)arbitration_key(f.can_id, f.extended, f.remote));
}

static PyObject *py_wire_bits(PyObject *self, PyObject *frame) {
    frame_t f;
    bits_t b;
    char out[MAX_STUFFED + TAIL_BITS];
    if (read_frame(frame, &f) < 0)
        return NULL;
    unstuffed(&f, &b);
    Py_DECREF(f.data_obj);
    int len = stuff(b.bit, b.n, out);
    memcpy(out + len, TAIL, TAIL_BITS);
    return PyUnicode_FromStringAndSize(out, len + TAIL_BITS);
}

static PyObject *py_crc15(PyObject *self, PyObject *bits) {
    PyObject *seq = PySequence_Fast(bits, "crc15() needs a sequence of bits");
    if (!seq)
        return NULL;
    uint32_t crc = 0;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    PyObject **items = PySequence_Fast_ITEMS(seq);
    for (Py_ssize_t i = 0; i < n; i++) {
        long bit = PyLong_AsLong(items[i]);
        if (bit == -1 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return NULL;
        }
        if (bit != 0 && bit != 1) {
            Py_DECREF(seq);
            PyErr_Format(PyExc_ValueError, "crc15() takes bits 0 or 1, got %ld at position %zd", bit, i);
            return NULL;
        }
        crc = crc15_step(crc, (uint32_t)bit);
    }
    Py_DECREF(seq);
    return PyLong_FromUnsignedLong(crc);
}

static PyObject *py_arbitration_key(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *names[] = {"can_id", "extended", "remote", NULL};
    unsigned long can_id;
    int extended = 0, remote = 0;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "k|pp:arbitration_key", names, &can_id, &extended, &remote))
        return NULL;
    if (can_id > (extended ? 0x1FFFFFFFul : 0x7FFul)) {
        PyErr_Format(PyExc_ValueError, "can_id 0x%lX is not a valid %s identifier", can_id,
                     extended ? "29-bit" : "11-bit");
        return NULL;
    }
    return PyLong_FromUnsignedLong(arbitration_key((uint32_t)can_id, extended, remote));
}

/* ---------------------------------------------------------------------------------------------------------
 * Tyres and the single-track plant
 */

#define PACEJKA_SHAPE 1.3 /* C of the magic formula */

enum { TYRE_FIALA = 0, TYRE_PACEJKA = 1 };

typedef struct {
    int model;
    double coef; /* Fiala: Cα/(3μFz); Pacejka: B = Cα/(C·μFz) */
    double fmax; /* μ·Fz */
} tyre_t;

static double tyre_force(const tyre_t *t, double alpha) {
    if (t->model == TYRE_FIALA) {
        double z = t->coef * tan(alpha);
        if (z >= 1.0)
            return t->fmax;
        if (z <= -1.0)
            return -t->fmax;
        double rest = 1.0 - fabs(z);
        return copysign(t->fmax * (1.0 - rest * rest * rest), z);
    }
    return t->fmax * sin(PACEJKA_SHAPE * atan(t->coef * alpha));
}

static int read_tyre(int model, double coef, double fmax, tyre_t *t) {
    if (model != TYRE_FIALA && model != TYRE_PACEJKA) {
        PyErr_Format(PyExc_ValueError, "unknown tyre model number %d", model);
        return -1;
    }
    t->model = model;
    t->coef = coef;
    t->fmax = fmax;
    return 0;
}

static PyObject *py_tyre_force(PyObject *self, PyObject *args) {
    int model;
    double coef, fmax, alpha;
    tyre_t t;
    if (!PyArg_ParseTuple(args, "iddd:tyre_force", &model, &coef, &fmax, &alpha) || read_tyre(model, coef, fmax, &t))
        return NULL;
    return PyFloat_FromDouble(tyre_force(&t, alpha));
}

/* Road-wheel angle after h seconds of dδ/dt = clip((target − δ)/lag, ±rate), solved exactly. */
static double actuator_step(double delta, double target, double h, double lag, double rate) {
    double error = target - delta;
    double band = rate * lag; /* below this error the lag is not rate limited */
    if (fabs(error) > band) {
        double ramp_time = (fabs(error) - band) / rate;
        if (h <= ramp_time)
            return delta + copysign(rate * h, error);
        h -= ramp_time;
        error = copysign(band, error);
    }
    if (lag == 0.0)
        return target;
    return target - error * exp(-h / lag);
}

static PyObject *py_actuator_step(PyObject *self, PyObject *args) {
    double delta, target, h, lag, rate;
    if (!PyArg_ParseTuple(args, "ddddd:actuator_step", &delta, &target, &h, &lag, &rate))
        return NULL;
    return PyFloat_FromDouble(actuator_step(delta, target, h, lag, rate));
}

typedef struct {
    PyObject_HEAD
    double lf, lr, m, iz, steer_lag, steer_rate;
    tyre_t front, rear;
    double vx, vy, r, psi, x, y, delta, target, t;
} SingleTrack;

typedef struct {
    double vx, inv_vx, lf, lr, inv_m, lf_iz, lr_iz;
    const tyre_t *front, *rear;
} step_consts;

/* (v̇y, ṙ) of the single-track equations. */
static void accel(const step_consts *c, double vy, double r, double delta, double cos_delta, double *a, double *b) {
    double fyf = tyre_force(c->front, delta - atan((vy + c->lf * r) * c->inv_vx)) * cos_delta;
    double fyr = tyre_force(c->rear, atan((c->lr * r - vy) * c->inv_vx));
    *a = (fyf + fyr) * c->inv_m - c->vx * r;
    *b = c->lf_iz * fyf - c->lr_iz * fyr;
}

/* One RK4 step of h seconds; the actuator is integrated exactly, so RK4 sees the exact δ at its stages. */
static void rk4_step(SingleTrack *s, double h) {
    step_consts c = {s->vx, 1.0 / s->vx, s->lf, s->lr, 1.0 / s->m, s->lf / s->iz, s->lr / s->iz, &s->front, &s->rear};
    double vx = s->vx;
    double d0 = s->delta;
    double dh = actuator_step(d0, s->target, 0.5 * h, s->steer_lag, s->steer_rate);
    double d1 = actuator_step(d0, s->target, h, s->steer_lag, s->steer_rate);
    double cos_dh = cos(dh);
    double g = 0.5 * h;
    double a1, b1, a2, b2, a3, b3, a4, b4;
    double vy1 = s->vy, r1 = s->r, psi1 = s->psi;
    accel(&c, vy1, r1, d0, cos(d0), &a1, &b1);
    double vy2 = vy1 + g * a1, r2 = r1 + g * b1, psi2 = psi1 + g * r1;
    accel(&c, vy2, r2, dh, cos_dh, &a2, &b2);
    double vy3 = vy1 + g * a2, r3 = r1 + g * b2, psi3 = psi1 + g * r2;
    accel(&c, vy3, r3, dh, cos_dh, &a3, &b3);
    double vy4 = vy1 + h * a3, r4 = r1 + h * b3, psi4 = psi1 + h * r3;
    accel(&c, vy4, r4, d1, cos(d1), &a4, &b4);
    double w = h / 6.0;
    s->vy = vy1 + w * (a1 + 2.0 * (a2 + a3) + a4);
    s->r = r1 + w * (b1 + 2.0 * (b2 + b3) + b4);
    s->psi = psi1 + w * (r1 + 2.0 * (r2 + r3) + r4);
    s->delta = d1;
    /* the path, Ẋ = vx·cos ψ − vy·sin ψ and Ẏ = vx·sin ψ + vy·cos ψ, at the same four stages */
    double c1 = cos(psi1), c2 = cos(psi2), c3 = cos(psi3), c4 = cos(psi4);
    double s1 = sin(psi1), s2 = sin(psi2), s3 = sin(psi3), s4 = sin(psi4);
    s->x += w * (vx * (c1 + 2.0 * (c2 + c3) + c4) - vy1 * s1 - 2.0 * (vy2 * s2 + vy3 * s3) - vy4 * s4);
    s->y += w * (vx * (s1 + 2.0 * (s2 + s3) + s4) + vy1 * c1 + 2.0 * (vy2 * c2 + vy3 * c3) + vy4 * c4);
}

static int SingleTrack_init(SingleTrack *self, PyObject *args, PyObject *kwargs) {
    static char *names[] = {"lf", "lr", "m", "iz", "steer_lag", "steer_rate", "vx", "front_model", "front_coef",
                            "front_fmax", "rear_model", "rear_coef", "rear_fmax", NULL};
    int fm, rm;
    double fc, ff, rc, rf;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "dddddddiddidd:SingleTrack", names, &self->lf, &self->lr,
                                     &self->m, &self->iz, &self->steer_lag, &self->steer_rate, &self->vx, &fm, &fc,
                                     &ff, &rm, &rc, &rf))
        return -1;
    if (read_tyre(fm, fc, ff, &self->front) || read_tyre(rm, rc, rf, &self->rear))
        return -1;
    self->vy = self->r = self->psi = self->x = self->y = self->delta = self->target = self->t = 0.0;
    return 0;
}

static PyObject *SingleTrack_advance(SingleTrack *self, PyObject *args) {
    double t, dt, eps;
    if (!PyArg_ParseTuple(args, "ddd:advance", &t, &dt, &eps))
        return NULL;
    int changed = 0;
    while (t - self->t > dt + eps) {
        rk4_step(self, dt);
        self->t += dt;
        changed = 1;
    }
    double h = t - self->t;
    if (h > eps) {
        rk4_step(self, h);
        changed = 1;
    }
    if (t != self->t) {
        self->t = t;
        changed = 1;
    }
    return PyBool_FromLong(changed);
}

static PyObject *SingleTrack_snapshot(SingleTrack *self, PyObject *arg) {
    double delta_cmd = PyFloat_AsDouble(arg);
    if (delta_cmd == -1.0 && PyErr_Occurred())
        return NULL;
    double vy = self->vy, r = self->r, delta = self->delta, vx = self->vx;
    double alpha_f = delta - atan((vy + self->lf * r) / vx);
    double alpha_r = atan((self->lr * r - vy) / vx);
    double fyf = tyre_force(&self->front, alpha_f), fyr = tyre_force(&self->rear, alpha_r);
    double ay = (fyf * cos(delta) + fyr) / self->m;
    return Py_BuildValue("(dddddddddddddd)", self->t, vx, vy, r, ay, fyf, fyr, delta, delta_cmd, alpha_f, alpha_r,
                         self->psi, self->x, self->y);
}

static PyMethodDef SingleTrack_methods[] = {
    {"advance", (PyCFunction)SingleTrack_advance, METH_VARARGS,
     "advance(t, dt, eps) -> changed: RK4 steps of dt to time t, the last one shortened to end at t; a last "
     "interval not longer than eps is absorbed into the step before it. True if the state or time changed."},
    {"snapshot", (PyCFunction)SingleTrack_snapshot, METH_O,
     "snapshot(delta_cmd) -> (t, vx, vy, r, ay, fyf, fyr, delta, delta_cmd, alpha_f, alpha_r, psi, x, y), the "
     "fields of canhil.vehicle.plant.PlantOutputs in order."},
    {NULL, NULL, 0, NULL},
};

#define STATE(name, doc) {#name, T_DOUBLE, offsetof(SingleTrack, name), 0, doc}
static PyMemberDef SingleTrack_members[] = {
    STATE(vx, "imposed longitudinal speed, m/s"),
    STATE(vy, "lateral velocity, m/s"),
    STATE(r, "yaw rate, rad/s"),
    STATE(psi, "yaw angle, rad"),
    STATE(x, "earth-frame position, m"),
    STATE(y, "earth-frame position, m"),
    STATE(delta, "road-wheel angle, rad"),
    STATE(target, "road-wheel angle the actuator follows (already clipped), rad"),
    STATE(t, "time, s"),
    {NULL, 0, 0, 0, NULL},
};

static PyTypeObject SingleTrackType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "canhil._core.SingleTrack",
    .tp_doc = PyDoc_STR("State and RK4 integration of the single-track plant (see canhil.vehicle.plant)."),
    .tp_basicsize = sizeof(SingleTrack),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)SingleTrack_init,
    .tp_methods = SingleTrack_methods,
    .tp_members = SingleTrack_members,
};

/* --------------------------------------------------------------------------------------------------------- */

static PyMethodDef core_methods[] = {
    {"frame_bits", py_frame_bits, METH_O,
     "frame_bits(frame) -> (exact bits, arbitration key) of a classical Frame: stuffing SOF..CRC, the fixed "
     "tail and the 3-bit intermission."},
    {"wire_bits", py_wire_bits, METH_O,
     "wire_bits(frame) -> the frame on the bus, SOF through intermission (acknowledged), as '0'/'1'."},
    {"crc15", py_crc15, METH_O, "crc15(bits) -> CRC-15 (CAN) of a sequence of bits 0/1, register from 0."},
    {"arbitration_key", (PyCFunction)(void (*)(void))py_arbitration_key, METH_VARARGS | METH_KEYWORDS,
     "arbitration_key(can_id, extended=False, remote=False) -> the arbitration bits as an integer (smaller wins)."},
    {"tyre_force", py_tyre_force, METH_VARARGS,
     "tyre_force(model, coef, fmax, alpha) -> lateral force (N) of tyre model 0 (Fiala) or 1 (Pacejka)."},
    {"actuator_step", py_actuator_step, METH_VARARGS,
     "actuator_step(delta, target, h, lag, rate) -> road-wheel angle after h s of "
     "dδ/dt = clip((target − δ)/lag, ±rate), solved exactly."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef core_module = {
    PyModuleDef_HEAD_INIT, "canhil._core",
    "The compiled inner loops of canhil: CAN frame bits, the tyre models and the plant's RK4 step.", -1,
    core_methods,
};

PyMODINIT_FUNC PyInit__core(void) {
    if (PyType_Ready(&SingleTrackType) < 0)
        return NULL;
    STR_CAN_ID = PyUnicode_InternFromString("can_id");
    STR_EXTENDED = PyUnicode_InternFromString("extended");
    STR_REMOTE = PyUnicode_InternFromString("remote");
    STR_DLC = PyUnicode_InternFromString("dlc");
    STR_DATA = PyUnicode_InternFromString("data");
    if (!STR_CAN_ID || !STR_EXTENDED || !STR_REMOTE || !STR_DLC || !STR_DATA)
        return NULL;
    PyObject *m = PyModule_Create(&core_module);
    if (!m)
        return NULL;
    Py_INCREF(&SingleTrackType);
    if (PyModule_AddObject(m, "SingleTrack", (PyObject *)&SingleTrackType) < 0 ||
        PyModule_AddIntConstant(m, "TYRE_FIALA", TYRE_FIALA) < 0 ||
        PyModule_AddIntConstant(m, "TYRE_PACEJKA", TYRE_PACEJKA) < 0 ||
        PyModule_AddObject(m, "PACEJKA_SHAPE", PyFloat_FromDouble(PACEJKA_SHAPE)) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
