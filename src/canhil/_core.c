/* canhil._core: the inner loops that Python runs too slowly, and nothing else.
 *
 * - CAN frame bits: the arbitration key, CRC-15, bit stuffing and the exact length of a classical frame.
 *   No library counts bits on the wire; the engine needs the exact length of every frame it arbitrates.
 * - The bus engine's loop (arbitration, error frames, fault confinement), the restbus's release schedule
 *   with its random stream, and the bus statistics' accumulators: per frame, each cost more in Python than
 *   the emulated bus itself.
 * - The single-track plant's RK4 step with its steering actuator and tyre models: the vehicle ECU takes
 *   an RK4 step every emulated millisecond and at every bus event in between.
 * - The CommonRoad multi-body model's derivatives (the library's Python, operation by operation) and its RK4
 *   step, for the same reason: in Python one evaluation costs about 20 µs, and a step takes four.
 *
 * Each algorithm exists only here; the Python modules (canhil.bus.frame, engine, restbus, stats,
 * canhil.vehicle.tyre, canhil.vehicle.plant) validate input, name things and call in. The floating-point expressions keep the operation order
 * of the Python they replaced, and the build disables contraction into fused multiply-adds
 * (-ffp-contract=off), so results are the same bits as Python's float arithmetic and libm calls.
 */

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#ifndef SOURCE_SHA256 /* set by setup.py: the SHA-256 of this file, checked by canhil.compiled */
#define SOURCE_SHA256 ""
#endif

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

/* CRC-15 (CAN), one bit at a time: x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1, register from 0. */
static uint32_t crc15_step(uint32_t crc, uint32_t bit) {
    uint32_t next = bit ^ (crc >> 14);
    crc = (crc << 1) & 0x7FFFu;
    return next ? crc ^ CRC15_POLY : crc;
}

/* The same, eight bits at a time: CRC15_BYTE[x] is the register after the bits of x from a register of 0, and
 * the register's top eight bits enter with the next byte (the CRC is linear). Filled from crc15_step. */
static uint16_t CRC15_BYTE[256];

static void crc15_table(void) {
    for (uint32_t x = 0; x < 256; x++) {
        uint32_t crc = 0;
        for (int i = 7; i >= 0; i--)
            crc = crc15_step(crc, (x >> i) & 1u);
        CRC15_BYTE[x] = (uint16_t)crc;
    }
}

typedef unsigned __int128 u128;

/* CRC-15 of the n low bits of w, the most significant first. */
static uint32_t crc15_word(u128 w, int n) {
    uint32_t crc = 0;
    for (; n >= 8; n -= 8)
        crc = ((crc << 8) & 0x7FFFu) ^ CRC15_BYTE[((crc >> 7) ^ (uint32_t)(w >> (n - 8))) & 0xFFu];
    for (; n > 0; n--)
        crc = crc15_step(crc, (uint32_t)(w >> (n - 1)) & 1u);
    return crc;
}

/* The stuffer's state after a bit: the value of the current run and its length (1..4; a run of 5 has just
 * had its stuff bit, which begins a run of 1 of the other value). Before the first bit: no run. */
typedef struct {
    int bit, run;
} stuffer_t;

static const stuffer_t STUFFER_START = {-1, 0};

/* One bit through the stuffer: 1 if a stuff bit follows it (after five equal bits, a complementary bit, which
 * starts the next run). The one definition of stuffing; stuff() and STUFF_BYTE apply it. */
static int stuff_step(stuffer_t *s, int bit) {
    s->run = bit == s->bit ? s->run + 1 : 1;
    s->bit = bit;
    if (s->run == 5) {
        s->bit = 1 - bit;
        s->run = 1;
        return 1;
    }
    return 0;
}

/* Stuff bits into `out` and return the stuffed length. */
static int stuff(const uint8_t *bits, int n, char *out) {
    stuffer_t s = STUFFER_START;
    int len = 0;
    for (int i = 0; i < n; i++) {
        out[len++] = (char)('0' + bits[i]);
        if (stuff_step(&s, bits[i]))
            out[len++] = (char)('0' + s.bit);
    }
    return len;
}

/* Eight bits at a time: STUFF_BYTE[state][x] = the stuff bits among the bits of x (high nibble) and the state
 * after them (low nibble), for the 8 states (bit, run 1..4) and the start (8). */
#define STUFFER_STATES 9
static uint8_t STUFF_BYTE[STUFFER_STATES][256];

static int stuffer_index(stuffer_t s) { return s.run ? s.bit * 4 + s.run - 1 : 8; }

static stuffer_t stuffer_of(int index) {
    stuffer_t s = {index / 4, index % 4 + 1};
    return index == 8 ? STUFFER_START : s;
}

static void stuff_table(void) {
    for (int k = 0; k < STUFFER_STATES; k++)
        for (int x = 0; x < 256; x++) {
            stuffer_t s = stuffer_of(k);
            int count = 0;
            for (int i = 7; i >= 0; i--)
                count += stuff_step(&s, (x >> i) & 1);
            STUFF_BYTE[k][x] = (uint8_t)(count << 4 | stuffer_index(s));
        }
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

/* The fields of a classical frame into *f (data: borrowed, must outlive *f), checked so that no input can make
 * this code read out of bounds. */
static int fill_frame(frame_t *f, unsigned long can_id, int extended, int remote, long dlc, PyObject *data) {
    if (!PyBytes_Check(data)) {
        PyErr_SetString(PyExc_TypeError, "frame data must be bytes");
        return -1;
    }
    f->n = remote ? 0 : PyBytes_GET_SIZE(data);
    if (can_id > (extended ? 0x1FFFFFFFul : 0x7FFul) || dlc < 0 || dlc > 15 || f->n > 8) {
        PyErr_SetString(PyExc_ValueError, "not a classical CAN frame (identifier, DLC or length out of range)");
        return -1;
    }
    f->can_id = (uint32_t)can_id;
    f->extended = extended;
    f->remote = remote;
    f->dlc = (int)dlc;
    f->data = (const uint8_t *)PyBytes_AS_STRING(data);
    return 0;
}

/* Read a Frame's fields (already validated by Frame itself, and checked again by fill_frame). */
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
    if (fill_frame(f, can_id, extended, remote, dlc, v) < 0) {
        Py_DECREF(v);
        return -1;
    }
    f->data_obj = v;
    return 0;
}

/* SOF .. CRC sequence without stuff bits: the n low bits of *word, the first one most significant (at most 118
 * bits). */
static int unstuffed(const frame_t *f, u128 *word) {
    u128 w = 0;
    int n = 0;
#define PUT(value, width) (w = (w << (width)) | (u128)(value), n += (width))
    PUT(0, 1); /* SOF */
    if (f->extended) {
        PUT(f->can_id >> 18, 11);
        PUT(3, 2); /* SRR, IDE: recessive */
        PUT(f->can_id & 0x3FFFFu, 18);
        PUT(f->remote, 1);
        PUT(0, 2); /* r1, r0 */
    } else {
        PUT(f->can_id, 11);
        PUT(f->remote, 1);
        PUT(0, 2); /* IDE, r0 */
    }
    PUT(f->dlc, 4);
    for (Py_ssize_t i = 0; i < f->n; i++)
        PUT(f->data[i], 8);
    PUT(crc15_word(w, n), 15);
#undef PUT
    *word = w;
    return n;
}

/* The exact length of a classical frame: SOF .. CRC with stuff bits, then the tail. */
static int exact_length(const frame_t *f) {
    u128 w;
    int total = unstuffed(f, &w), n = total, stuffed = 0, state = stuffer_index(STUFFER_START);
    for (; n >= 8; n -= 8) {
        uint8_t e = STUFF_BYTE[state][(uint32_t)(w >> (n - 8)) & 0xFFu];
        stuffed += e >> 4;
        state = e & 0xF;
    }
    stuffer_t s = stuffer_of(state);
    for (; n > 0; n--)
        stuffed += stuff_step(&s, (int)(w >> (n - 1)) & 1);
    return total + stuffed + TAIL_BITS;
}

static PyObject *py_frame_bits(PyObject *self, PyObject *frame) {
    frame_t f;
    if (read_frame(frame, &f) < 0)
        return NULL;
    long bits = exact_length(&f);
    Py_DECREF(f.data_obj);
    return Py_BuildValue("(lk)", bits, (unsigned long)arbitration_key(f.can_id, f.extended, f.remote));
}

/* frame_length(can_id, extended, remote, dlc, data): frame_bits' exact length from the fields themselves, for a
 * caller that holds them apart (a log's review, once per frame): no frame object to make and read attributes
 * of, no arbitration key. */
static PyObject *py_frame_length(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5) {
        PyErr_Format(PyExc_TypeError, "frame_length() takes can_id, extended, remote, dlc, data (%zd given)", nargs);
        return NULL;
    }
    frame_t f;
    unsigned long can_id = PyLong_AsUnsignedLong(args[0]);
    long dlc = PyLong_AsLong(args[3]);
    int extended = PyObject_IsTrue(args[1]), remote = PyObject_IsTrue(args[2]);
    if ((can_id == (unsigned long)-1 || dlc == -1 || extended < 0 || remote < 0) && PyErr_Occurred())
        return NULL;
    if (fill_frame(&f, can_id, extended, remote, dlc, args[4]) < 0)
        return NULL;
    return PyLong_FromLong(exact_length(&f));
}

static PyObject *py_wire_bits(PyObject *self, PyObject *frame) {
    frame_t f;
    bits_t b;
    u128 w;
    char out[MAX_STUFFED + TAIL_BITS];
    if (read_frame(frame, &f) < 0)
        return NULL;
    b.n = unstuffed(&f, &w);
    Py_DECREF(f.data_obj);
    for (int i = 0; i < b.n; i++)
        b.bit[i] = (uint8_t)(w >> (b.n - 1 - i)) & 1u;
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
 * The bus engine (canhil.bus.engine.BusEngine): arbitration among the nodes' queues, exact frame times,
 * error frames and fault confinement. The engine costs a few heap operations per frame, which Python made
 * several times slower than the bus itself; here it is the same algorithm, step for step.
 *
 * Bit times are Python ints or Fractions. A bit time is held as an int64 where it is a Python int that fits,
 * else as the Python number itself, and arithmetic on the latter goes through Python's operators, so a run
 * with Fraction times is exact and gives the same values (and types) as the Python code did.
 */

typedef struct {
    int64_t i;
    PyObject *o; /* owned; NULL: the value is i */
} bt_t;

#define BT(v) ((bt_t){(v), NULL})

static PyObject *bt_obj(bt_t a) {
    if (a.o) {
        Py_INCREF(a.o);
        return a.o;
    }
    return PyLong_FromLongLong(a.i);
}

/* A new bit time from a Python number (a new reference where it is kept as an object). */
static int bt_from(PyObject *v, bt_t *out) {
    if (PyLong_CheckExact(v)) {
        int overflow;
        long long x = PyLong_AsLongLongAndOverflow(v, &overflow);
        if (x == -1 && PyErr_Occurred())
            return -1;
        if (!overflow) {
            *out = BT(x);
            return 0;
        }
    }
    Py_INCREF(v);
    *out = (bt_t){0, v};
    return 0;
}

/* Steals r (a new reference or NULL). */
static int bt_steal(PyObject *r, bt_t *out) {
    if (!r)
        return -1;
    int rc = bt_from(r, out);
    Py_DECREF(r);
    return rc;
}

static bt_t bt_copy(bt_t a) {
    Py_XINCREF(a.o);
    return a;
}

static void bt_clear(bt_t *a) {
    Py_CLEAR(a->o);
    a->i = 0;
}

/* dst = src (dst's old value released). */
static void bt_set(bt_t *dst, bt_t src) {
    Py_XINCREF(src.o);
    Py_XDECREF(dst->o);
    *dst = src;
}

/* dst = src, taking over src's reference. */
static void bt_move(bt_t *dst, bt_t src) {
    Py_XDECREF(dst->o);
    *dst = src;
}

static int bt_binop(bt_t a, bt_t b, int subtract, bt_t *out) {
    if (!a.o && !b.o) {
        int64_t r;
        if (!(subtract ? __builtin_sub_overflow(a.i, b.i, &r) : __builtin_add_overflow(a.i, b.i, &r))) {
            *out = BT(r);
            return 0;
        }
    }
    PyObject *x = bt_obj(a), *y = x ? bt_obj(b) : NULL, *r = NULL;
    if (x && y)
        r = subtract ? PyNumber_Subtract(x, y) : PyNumber_Add(x, y);
    Py_XDECREF(x);
    Py_XDECREF(y);
    return bt_steal(r, out);
}

static int bt_add(bt_t a, bt_t b, bt_t *out) { return bt_binop(a, b, 0, out); }
static int bt_sub(bt_t a, bt_t b, bt_t *out) { return bt_binop(a, b, 1, out); }

/* a < b (op Py_LT) or a <= b (Py_LE): 1 or 0, -1 on error. */
static int bt_compare(bt_t a, bt_t b, int op) {
    if (!a.o && !b.o)
        return op == Py_LT ? a.i < b.i : a.i <= b.i;
    PyObject *x = bt_obj(a), *y = x ? bt_obj(b) : NULL;
    int r = x && y ? PyObject_RichCompareBool(x, y, op) : -1;
    Py_XDECREF(x);
    Py_XDECREF(y);
    return r;
}

#define BT_LT(a, b) bt_compare((a), (b), Py_LT)
#define BT_LE(a, b) bt_compare((a), (b), Py_LE)

/* (a - b) // d for a whole number d > 0, as an int64. */
static int bt_floordiv_diff(bt_t a, bt_t b, int64_t d, int64_t *out) {
    bt_t diff;
    if (bt_sub(a, b, &diff) < 0)
        return -1;
    if (!diff.o) {
        int64_t q = diff.i / d;
        if ((diff.i % d != 0) && (diff.i < 0))
            q--;
        *out = q;
        return 0;
    }
    PyObject *dd = PyLong_FromLongLong(d), *q = dd ? PyNumber_FloorDivide(diff.o, dd) : NULL;
    Py_XDECREF(dd);
    bt_clear(&diff);
    if (!q)
        return -1;
    long long v = PyLong_AsLongLong(q);
    Py_DECREF(q);
    if (v == -1 && PyErr_Occurred())
        return -1;
    *out = v;
    return 0;
}

/* -- FrameRecord ------------------------------------------------------------------------------------------ */

typedef struct {
    PyObject_HEAD
    PyObject *node; /* the node's name */
    PyObject *frame; /* NULL until asked for when lazy is set */
    PyObject *lazy;  /* a restbus frame with zero bytes: frame is lazy.with_data(payload) */
    PyObject *tag;
    bt_t queued, start, end, bits;
    uint8_t payload[8], payload_n;
    char has_start, has_end, lost, remote;
    int retries;
    uint64_t key; /* arbitration key */
    int64_t seq;  /* queue order */
    int node_index;
} Record;

static PyTypeObject RecordType;

static int Record_traverse(Record *self, visitproc visit, void *arg) {
    Py_VISIT(self->node);
    Py_VISIT(self->frame);
    Py_VISIT(self->lazy);
    Py_VISIT(self->tag);
    return 0;
}

static int Record_clear(Record *self) {
    Py_CLEAR(self->node);
    Py_CLEAR(self->frame);
    Py_CLEAR(self->lazy);
    Py_CLEAR(self->tag);
    return 0;
}

static void Record_dealloc(Record *self) {
    PyObject_GC_UnTrack(self);
    Record_clear(self);
    bt_clear(&self->queued);
    bt_clear(&self->start);
    bt_clear(&self->end);
    bt_clear(&self->bits);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject *get_bt(bt_t *v, char present) {
    if (!present)
        Py_RETURN_NONE;
    return bt_obj(*v);
}

static int set_bt(bt_t *v, char *present, PyObject *value) {
    if (!value) {
        PyErr_SetString(PyExc_AttributeError, "cannot delete a FrameRecord field");
        return -1;
    }
    if (present && value == Py_None) {
        bt_clear(v);
        *present = 0;
        return 0;
    }
    bt_t t;
    if (bt_from(value, &t) < 0)
        return -1;
    bt_move(v, t);
    if (present)
        *present = 1;
    return 0;
}

static PyObject *STR_WITH_DATA, *STR_REMOTE_ATTR;

/* The record's frame (a borrowed reference; NULL on error), built on first use for a restbus release. */
static PyObject *record_frame(Record *r) {
    if (!r->frame) {
        PyObject *data = PyBytes_FromStringAndSize((const char *)r->payload, r->payload_n);
        r->frame = data ? PyObject_CallMethodOneArg(r->lazy, STR_WITH_DATA, data) : NULL;
        Py_XDECREF(data);
        if (r->frame)
            Py_CLEAR(r->lazy);
    }
    return r->frame;
}

static PyObject *Record_get_frame(Record *s, void *c) {
    PyObject *f = record_frame(s);
    Py_XINCREF(f);
    return f;
}

static int Record_set_frame(Record *s, PyObject *v, void *c) {
    if (!v) {
        PyErr_SetString(PyExc_AttributeError, "cannot delete a FrameRecord field");
        return -1;
    }
    Py_INCREF(v);
    Py_XSETREF(s->frame, v);
    Py_CLEAR(s->lazy);
    return 0;
}

static PyObject *Record_get_queued(Record *s, void *c) { return bt_obj(s->queued); }
static PyObject *Record_get_bits(Record *s, void *c) { return bt_obj(s->bits); }
static PyObject *Record_get_start(Record *s, void *c) { return get_bt(&s->start, s->has_start); }
static PyObject *Record_get_end(Record *s, void *c) { return get_bt(&s->end, s->has_end); }
static int Record_set_queued(Record *s, PyObject *v, void *c) { return set_bt(&s->queued, NULL, v); }
static int Record_set_bits(Record *s, PyObject *v, void *c) { return set_bt(&s->bits, NULL, v); }
static int Record_set_start(Record *s, PyObject *v, void *c) { return set_bt(&s->start, &s->has_start, v); }
static int Record_set_end(Record *s, PyObject *v, void *c) { return set_bt(&s->end, &s->has_end, v); }

static PyObject *Record_get_response(Record *s, void *c) {
    if (s->lost || !s->has_end)
        Py_RETURN_NONE;
    bt_t r;
    if (bt_sub(s->end, s->queued, &r) < 0)
        return NULL;
    PyObject *out = bt_obj(r);
    bt_clear(&r);
    return out;
}

static PyObject *Record_repr(Record *s) {
    PyObject *q = bt_obj(s->queued), *st = get_bt(&s->start, s->has_start), *e = get_bt(&s->end, s->has_end),
             *b = bt_obj(s->bits), *r = NULL;
    if (q && st && e && b && record_frame(s))
        r = PyUnicode_FromFormat("FrameRecord(node=%R, frame=%R, queued=%R, start=%R, end=%R, retries=%d, "
                                 "lost=%s, tag=%R, bits=%R)", s->node, s->frame, q, st, e, s->retries,
                                 s->lost ? "True" : "False", s->tag, b);
    Py_XDECREF(q);
    Py_XDECREF(st);
    Py_XDECREF(e);
    Py_XDECREF(b);
    return r;
}

static PyGetSetDef Record_getset[] = {
    {"queued", (getter)Record_get_queued, (setter)Record_set_queued, "when it was queued, bit times", NULL},
    {"start", (getter)Record_get_start, (setter)Record_set_start, "start of its last attempt (None: not yet)", NULL},
    {"end", (getter)Record_get_end, (setter)Record_set_end, "its end of frame, or when it was given up", NULL},
    {"bits", (getter)Record_get_bits, (setter)Record_set_bits, "bus time of one successful attempt", NULL},
    {"response", (getter)Record_get_response, NULL, "queued -> end of frame, bit times (None unless delivered)",
     NULL},
    {"frame", (getter)Record_get_frame, (setter)Record_set_frame, "the frame (Frame or FdFrame)", NULL},
    {NULL},
};

static PyMemberDef Record_members[] = {
    {"node", T_OBJECT, offsetof(Record, node), 0, "the transmitting node"},
    {"key", T_ULONGLONG, offsetof(Record, key), READONLY, "the frame's arbitration key (smaller wins)"},
    {"remote", T_BOOL, offsetof(Record, remote), READONLY, "a remote frame"},
    {"tag", T_OBJECT, offsetof(Record, tag), 0, "what the caller queued with it"},
    {"retries", T_INT, offsetof(Record, retries), 0, "attempts destroyed by an error frame"},
    {"lost", T_BOOL, offsetof(Record, lost), 0, "given up: its node went bus-off or its retry limit was reached"},
    {NULL},
};

static PyTypeObject RecordType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "canhil.bus.engine.FrameRecord",
    .tp_doc = PyDoc_STR("One frame's life on the bus; start/end are those of its successful (last) attempt. A lost "
                        "frame (its node went bus-off, or its retry limit was reached) has lost=True and end set to "
                        "the instant it was given up."),
    .tp_basicsize = sizeof(Record),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_dealloc = (destructor)Record_dealloc,
    .tp_traverse = (traverseproc)Record_traverse,
    .tp_clear = (inquiry)Record_clear,
    .tp_repr = (reprfunc)Record_repr,
    .tp_getset = Record_getset,
    .tp_members = Record_members,
};

/* -- queues of records -------------------------------------------------------------------------------------- */

typedef struct {
    Record **a;
    Py_ssize_t head, len, cap;
} rqueue_t; /* first in, first out; owns its references */

static int rq_push(rqueue_t *q, Record *r) {
    if (q->head + q->len == q->cap) {
        if (q->head > q->len) { /* more than half is free at the front: move down */
            memmove(q->a, q->a + q->head, q->len * sizeof(Record *));
            q->head = 0;
        } else {
            Py_ssize_t cap = q->cap ? 2 * q->cap : 16;
            Record **a = PyMem_Realloc(q->a, cap * sizeof(Record *));
            if (!a) {
                PyErr_NoMemory();
                return -1;
            }
            q->a = a;
            q->cap = cap;
        }
    }
    Py_INCREF(r);
    q->a[q->head + q->len++] = r;
    return 0;
}

static Record *rq_front(rqueue_t *q) { return q->len ? q->a[q->head] : NULL; }

static Record *rq_pop(rqueue_t *q) { /* the caller gets the reference */
    Record *r = q->a[q->head++];
    if (--q->len == 0)
        q->head = 0;
    return r;
}

static void rq_clear(rqueue_t *q) {
    while (q->len)
        Py_DECREF(rq_pop(q));
}

static void rq_free(rqueue_t *q) {
    rq_clear(q);
    PyMem_Free(q->a);
    q->a = NULL;
    q->cap = 0;
}

/* -- the engine --------------------------------------------------------------------------------------------- */

#define PASSIVE_LIMIT 128
#define BUS_OFF_LIMIT 256
#define RECOVERY_SEQUENCES 128
#define RECESSIVE_SEQUENCE_BITS 11
#define SUSPEND_BITS 8

typedef struct {
    PyObject *name;
    int fifo;
    long retry_limit; /* -1: none */
    long tec, rec;
    int bus_off;
    int64_t seen; /* sequences of 11 recessive bits seen while bus-off */
    bt_t suspended_until;
    int head_queued; /* FIFO: its oldest frame is in the ready heap */
    int plain;       /* priority queue and not bus-off: a released frame goes straight into the heap */
    rqueue_t waiting; /* FIFO: frames behind the oldest */
} node_t;

typedef struct {
    PyObject_HEAD
    PyObject *timing, *faults, *on_error, *bus_offs;
    PyObject *fd_type, *fraction_type, *error_frame_type, *input_error, *bus_error;
    PyObject *names; /* name -> node index */
    node_t *nodes;
    int n_nodes;
    rqueue_t arrivals;
    Record **heap; /* ready frames, a binary heap by (key, seq) */
    Py_ssize_t heap_len, heap_cap;
    rqueue_t lost; /* frames queued at a bus-off node, returned by the next advance() */
    int *bus_off; /* indices of the bus-off nodes, in the order they went bus-off */
    int n_bus_off;
    int64_t seq;
    long error_frames;
    bt_t free, run_start, bound, last_at, cur_end;
    Record *cur;
    PyObject *cur_error; /* the error bit of the attempt under way (an int, or a Fraction in a CAN FD data phase);
                            NULL: none */
    int receivers_counting; /* some node has REC > 0 */
} Engine;

static PyObject *STR_TAKE, *STR_PEEK, *STR_ERROR_FRAME_BITS, *STR_CHARGE, *STR_NO_NODE, *STR_EXACT, *STR_LENGTH,
    *STR_TAG;

static inline int rec_before(const Record *a, const Record *b) {
    return a->key < b->key || (a->key == b->key && a->seq < b->seq);
}

static int heap_push(Engine *e, Record *r) { /* takes a new reference */
    if (e->heap_len == e->heap_cap) {
        Py_ssize_t cap = e->heap_cap ? 2 * e->heap_cap : 64;
        Record **h = PyMem_Realloc(e->heap, cap * sizeof(Record *));
        if (!h) {
            PyErr_NoMemory();
            return -1;
        }
        e->heap = h;
        e->heap_cap = cap;
    }
    Py_INCREF(r);
    Record **h = e->heap;
    Py_ssize_t i = e->heap_len++;
    while (i > 0) {
        Py_ssize_t parent = (i - 1) / 2;
        if (!rec_before(r, h[parent]))
            break;
        h[i] = h[parent];
        i = parent;
    }
    h[i] = r;
    return 0;
}

static Record *heap_pop(Engine *e) { /* the caller gets the reference */
    Record **h = e->heap;
    Record *top = h[0];
    Record *last = h[--e->heap_len];
    Py_ssize_t n = e->heap_len, i = 0;
    if (n) {
        for (;;) {
            Py_ssize_t child = 2 * i + 1;
            if (child >= n)
                break;
            if (child + 1 < n && rec_before(h[child + 1], h[child]))
                child++;
            if (!rec_before(h[child], last))
                break;
            h[i] = h[child];
            i = child;
        }
        h[i] = last;
    }
    return top;
}

static int Engine_traverse(Engine *self, visitproc visit, void *arg) {
    Py_VISIT(self->timing);
    Py_VISIT(self->faults);
    Py_VISIT(self->on_error);
    Py_VISIT(self->bus_offs);
    Py_VISIT(self->fd_type);
    Py_VISIT(self->fraction_type);
    Py_VISIT(self->error_frame_type);
    Py_VISIT(self->input_error);
    Py_VISIT(self->bus_error);
    Py_VISIT(self->names);
    Py_VISIT(self->cur);
    Py_VISIT(self->cur_error);
    for (Py_ssize_t i = 0; i < self->heap_len; i++)
        Py_VISIT(self->heap[i]);
    for (Py_ssize_t i = 0; i < self->arrivals.len; i++)
        Py_VISIT(self->arrivals.a[self->arrivals.head + i]);
    for (Py_ssize_t i = 0; i < self->lost.len; i++)
        Py_VISIT(self->lost.a[self->lost.head + i]);
    for (int k = 0; k < self->n_nodes; k++) {
        rqueue_t *w = &self->nodes[k].waiting;
        for (Py_ssize_t i = 0; i < w->len; i++)
            Py_VISIT(w->a[w->head + i]);
    }
    return 0;
}

static int Engine_clear(Engine *self) {
    Py_CLEAR(self->timing);
    Py_CLEAR(self->faults);
    Py_CLEAR(self->on_error);
    Py_CLEAR(self->bus_offs);
    Py_CLEAR(self->fd_type);
    Py_CLEAR(self->fraction_type);
    Py_CLEAR(self->error_frame_type);
    Py_CLEAR(self->input_error);
    Py_CLEAR(self->bus_error);
    Py_CLEAR(self->names);
    Py_CLEAR(self->cur);
    Py_CLEAR(self->cur_error);
    while (self->heap_len)
        Py_DECREF(heap_pop(self));
    rq_clear(&self->arrivals);
    rq_clear(&self->lost);
    for (int k = 0; k < self->n_nodes; k++)
        rq_clear(&self->nodes[k].waiting);
    return 0;
}

static void Engine_dealloc(Engine *self) {
    PyObject_GC_UnTrack(self);
    Engine_clear(self);
    for (int k = 0; k < self->n_nodes; k++) {
        Py_XDECREF(self->nodes[k].name);
        bt_clear(&self->nodes[k].suspended_until);
        rq_free(&self->nodes[k].waiting);
    }
    PyMem_Free(self->nodes);
    PyMem_Free(self->heap);
    PyMem_Free(self->bus_off);
    rq_free(&self->arrivals);
    rq_free(&self->lost);
    bt_clear(&self->free);
    bt_clear(&self->run_start);
    bt_clear(&self->bound);
    bt_clear(&self->last_at);
    bt_clear(&self->cur_end);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Engine_init(Engine *self, PyObject *args, PyObject *kwargs) {
    static char *names[] = {"timing", "faults", "on_error", "fd_type", "fraction_type", "error_frame_type",
                            "input_error", "bus_error", NULL};
    PyObject *timing, *faults, *on_error, *fd, *fraction, *error_frame, *input_error, *bus_error;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOOOOO:Engine", names, &timing, &faults, &on_error, &fd,
                                     &fraction, &error_frame, &input_error, &bus_error))
        return -1;
    if (self->names) {
        PyErr_SetString(PyExc_RuntimeError, "an engine is initialised once");
        return -1;
    }
#define KEEP(field, value) do { Py_INCREF(value); Py_XSETREF(self->field, value); } while (0)
    KEEP(timing, timing);
    KEEP(faults, faults);
    KEEP(on_error, on_error);
    KEEP(fd_type, fd);
    KEEP(fraction_type, fraction);
    KEEP(error_frame_type, error_frame);
    KEEP(input_error, input_error);
    KEEP(bus_error, bus_error);
#undef KEEP
    self->bus_offs = PyDict_New();
    self->names = PyDict_New();
    if (!self->bus_offs || !self->names)
        return -1;
    self->run_start = BT(-RECESSIVE_SEQUENCE_BITS);
    return 0;
}

static PyObject *Engine_add_node(Engine *self, PyObject *args) {
    PyObject *name;
    int fifo;
    long retry_limit;
    if (!PyArg_ParseTuple(args, "Upl:_add_node", &name, &fifo, &retry_limit))
        return NULL;
    node_t *nodes = PyMem_Realloc(self->nodes, (self->n_nodes + 1) * sizeof(node_t));
    int *bus_off = nodes ? PyMem_Realloc(self->bus_off, (self->n_nodes + 1) * sizeof(int)) : NULL;
    if (nodes)
        self->nodes = nodes;
    if (bus_off)
        self->bus_off = bus_off;
    if (!nodes || !bus_off)
        return PyErr_NoMemory();
    PyObject *index = PyLong_FromLong(self->n_nodes);
    if (!index || PyDict_SetItem(self->names, name, index) < 0) {
        Py_XDECREF(index);
        return NULL;
    }
    Py_DECREF(index);
    node_t *n = &self->nodes[self->n_nodes++];
    memset(n, 0, sizeof(*n));
    Py_INCREF(name);
    n->name = name;
    n->fifo = fifo;
    n->retry_limit = retry_limit;
    n->plain = !fifo;
    Py_RETURN_NONE;
}

/* The node index of a name; else the Python side raises its error. */
static int engine_node(Engine *self, PyObject *name) {
    PyObject *index = PyDict_GetItemWithError(self->names, name);
    if (index)
        return (int)PyLong_AsLong(index);
    if (!PyErr_Occurred())
        Py_XDECREF(PyObject_CallMethodOneArg((PyObject *)self, STR_NO_NODE, name));
    return -1;
}

static PyObject *Engine_counters(Engine *self, PyObject *name) {
    int k = engine_node(self, name);
    if (k < 0)
        return NULL;
    node_t *n = &self->nodes[k];
    return Py_BuildValue("(llO)", n->tec, n->rec, n->bus_off ? Py_True : Py_False);
}

static PyObject *Engine_node_names(Engine *self, PyObject *unused) {
    PyObject *out = PyList_New(self->n_nodes);
    for (int k = 0; out && k < self->n_nodes; k++) {
        Py_INCREF(self->nodes[k].name);
        PyList_SET_ITEM(out, k, self->nodes[k].name);
    }
    return out;
}

static PyObject *Engine_get_backlog(Engine *self, void *c) {
    Py_ssize_t count = self->arrivals.len + (self->cur != NULL);
    for (Py_ssize_t i = 0; i < self->heap_len; i++)
        count += !self->heap[i]->lost;
    for (int k = 0; k < self->n_nodes; k++)
        count += self->nodes[k].waiting.len;
    return PyLong_FromSsize_t(count);
}

static int is_time(Engine *self, PyObject *v) {
    return PyLong_CheckExact(v) || PyObject_TypeCheck(v, (PyTypeObject *)self->fraction_type);
}

/* (bits, key, remote) of a frame as queue() charges it. */
static int charge(Engine *self, PyObject *frame, PyObject *length, bt_t *bits, uint64_t *key, char *remote) {
    int exact = length == STR_EXACT;
    if (!exact) {
        exact = PyUnicode_Check(length) ? PyUnicode_Compare(length, STR_EXACT) == 0 : 0;
        if (exact < 0 && PyErr_Occurred())
            return -1;
    }
    if (exact && Py_TYPE(frame) != (PyTypeObject *)self->fd_type) {
        frame_t f;
        if (read_frame(frame, &f) < 0)
            return -1;
        *bits = BT(exact_length(&f));
        Py_DECREF(f.data_obj);
        *key = arbitration_key(f.can_id, f.extended, f.remote);
        *remote = (char)f.remote;
        return 0;
    }
    /* CAN FD, worst-case lengths and bad lengths: the Python side */
    PyObject *r = PyObject_CallMethodObjArgs((PyObject *)self, STR_CHARGE, frame, length, NULL);
    if (!r)
        return -1;
    unsigned long long k = 0;
    int rc = -1;
    if (!PyTuple_Check(r) || PyTuple_GET_SIZE(r) != 2)
        PyErr_SetString(PyExc_TypeError, "_charge() must return (bits, key)");
    else if (!((k = PyLong_AsUnsignedLongLong(PyTuple_GET_ITEM(r, 1))) == (unsigned long long)-1 && PyErr_Occurred()))
        rc = bt_from(PyTuple_GET_ITEM(r, 0), bits);
    Py_DECREF(r);
    *key = k;
    if (rc == 0) {
        PyObject *rem = PyObject_GetAttr(frame, STR_REMOTE_ATTR);
        int is = rem ? PyObject_IsTrue(rem) : -1;
        Py_XDECREF(rem);
        if (is < 0) {
            bt_clear(bits);
            return -1;
        }
        *remote = (char)is;
    }
    return rc;
}

/* Frames are queued in time order and not before the last advance(). */
static int check_order(Engine *self, bt_t t) {
    int early = BT_LT(t, self->last_at);
    if (early == 0)
        early = BT_LT(t, self->bound);
    if (early > 0) {
        PyObject *at = bt_obj(t), *last = bt_obj(self->last_at), *bound = bt_obj(self->bound);
        if (at && last && bound)
            PyErr_Format(self->bus_error, "frames must be queued in time order and not before the last "
                         "advance(): got %S, last queued %S, advanced to %S", at, last, bound);
        Py_XDECREF(at);
        Py_XDECREF(last);
        Py_XDECREF(bound);
    }
    return early ? -1 : 0;
}

/* A new record of node k (frame NULL: the caller sets lazy); takes over bits. */
static Record *record_new(Engine *self, int k, PyObject *frame, PyObject *tag, bt_t bits, uint64_t key) {
    Record *r = PyObject_GC_New(Record, &RecordType);
    if (!r) {
        bt_clear(&bits);
        return NULL;
    }
    Py_INCREF(self->nodes[k].name);
    r->node = self->nodes[k].name;
    Py_XINCREF(frame);
    r->frame = frame;
    r->lazy = NULL;
    Py_INCREF(tag);
    r->tag = tag;
    r->queued = r->start = r->end = BT(0);
    r->bits = bits;
    r->payload_n = 0;
    r->has_start = r->has_end = r->lost = r->remote = 0;
    r->retries = 0;
    r->key = key;
    r->seq = 0;
    r->node_index = k;
    PyObject_GC_Track(r);
    return r;
}

/* Queue r at bit time t (checked with check_order). */
static int engine_push(Engine *self, Record *r, bt_t t) {
    bt_set(&r->queued, t);
    r->seq = ++self->seq;
    if (rq_push(&self->arrivals, r) < 0)
        return -1;
    bt_set(&self->last_at, t);
    return 0;
}

static PyObject *Engine_queue(Engine *self, PyObject *const *args, Py_ssize_t nargs, PyObject *kwnames) {
    PyObject *node_name, *frame, *at, *tag = Py_None, *length = STR_EXACT;
    Py_ssize_t nkw = kwnames ? PyTuple_GET_SIZE(kwnames) : 0;
    if (nargs < 3 || nargs > 4) {
        PyErr_Format(PyExc_TypeError, "queue() takes node, frame, at and an optional tag (%zd given)", nargs);
        return NULL;
    }
    node_name = args[0];
    frame = args[1];
    at = args[2];
    if (nargs == 4)
        tag = args[3];
    for (Py_ssize_t i = 0; i < nkw; i++) {
        PyObject *kw = PyTuple_GET_ITEM(kwnames, i);
        if (kw == STR_LENGTH || PyUnicode_Compare(kw, STR_LENGTH) == 0)
            length = args[nargs + i];
        else if (nargs == 3 && (kw == STR_TAG || PyUnicode_Compare(kw, STR_TAG) == 0))
            tag = args[nargs + i];
        else {
            PyErr_Format(PyExc_TypeError, "queue() got an unexpected keyword argument %R", kw);
            return NULL;
        }
    }
    int k = engine_node(self, node_name);
    if (k < 0)
        return NULL;
    if (!is_time(self, at)) {
        PyErr_Format(self->input_error,
                     "queue time must be an int or Fraction of bit times (see BitTiming.bits_at), got %R", at);
        return NULL;
    }
    bt_t t, bits = BT(0);
    uint64_t key;
    char remote = 0;
    if (bt_from(at, &t) < 0)
        return NULL;
    if (check_order(self, t) < 0 || charge(self, frame, length, &bits, &key, &remote) < 0) {
        bt_clear(&t);
        return NULL;
    }
    Record *r = record_new(self, k, frame, tag, bits, key);
    if (r) {
        r->remote = remote;
        if (engine_push(self, r, t) < 0)
            Py_CLEAR(r);
    }
    bt_clear(&t);
    return (PyObject *)r;
}

/* When a bus-off node will have seen 128 x 11 recessive bits if the bus stays idle. */
static int recovery_time(Engine *self, node_t *n, bt_t *out) {
    return bt_add(self->run_start, BT(RECESSIVE_SEQUENCE_BITS * (RECOVERY_SEQUENCES - n->seen)), out);
}

static void recover(Engine *self, int k) {
    node_t *n = &self->nodes[k];
    n->bus_off = 0;
    n->tec = n->rec = 0;
    n->seen = 0;
    n->plain = !n->fifo;
    bt_move(&n->suspended_until, BT(0));
    for (int i = 0; i < self->n_bus_off; i++)
        if (self->bus_off[i] == k) {
            memmove(self->bus_off + i, self->bus_off + i + 1, (self->n_bus_off - i - 1) * sizeof(int));
            self->n_bus_off--;
            break;
        }
}

static int recover_due(Engine *self, bt_t t) {
    int due[self->n_bus_off + 1], n_due = 0;
    for (int i = 0; i < self->n_bus_off; i++) {
        bt_t r;
        if (recovery_time(self, &self->nodes[self->bus_off[i]], &r) < 0)
            return -1;
        int le = BT_LE(r, t);
        bt_clear(&r);
        if (le < 0)
            return -1;
        if (le)
            due[n_due++] = self->bus_off[i];
    }
    for (int i = 0; i < n_due; i++)
        recover(self, due[i]);
    return 0;
}

static void mark_lost(Record *r, bt_t end) {
    r->lost = 1;
    bt_set(&r->end, end);
    r->has_end = 1;
}

/* A queued frame reaches its node's transmit queue (or is lost if the node is bus-off); steals r. */
static int release(Engine *self, Record *r) {
    node_t *n = &self->nodes[r->node_index];
    int rc = 0;
    if (n->bus_off) {
        bt_t rt;
        if (recovery_time(self, n, &rt) < 0)
            goto fail;
        int le = BT_LE(rt, r->queued);
        bt_clear(&rt);
        if (le < 0)
            goto fail;
        if (le)
            recover(self, r->node_index);
        else {
            mark_lost(r, r->queued);
            rc = rq_push(&self->lost, r);
            Py_DECREF(r);
            return rc;
        }
    }
    if (n->fifo && n->head_queued)
        rc = rq_push(&n->waiting, r);
    else {
        n->head_queued = 1;
        rc = heap_push(self, r);
    }
    Py_DECREF(r);
    return rc;
fail:
    Py_DECREF(r);
    return -1;
}

/* Pop the winner among frames pending at t into *winner; else *winner = NULL and *later (has_later) the
 * earliest time one becomes eligible. */
static int pick(Engine *self, bt_t t, Record **winner, bt_t *later, int *has_later) {
    *winner = NULL;
    *has_later = 0;
    if (self->heap_len) { /* the usual case: the best frame is pending and its node may send */
        Record *r = self->heap[0];
        if (!r->lost) {
            int ok = BT_LE(r->queued, t);
            if (ok > 0)
                ok = BT_LE(self->nodes[r->node_index].suspended_until, t);
            if (ok < 0)
                return -1;
            if (ok) {
                *winner = heap_pop(self);
                return 0;
            }
        }
    }
    Py_ssize_t n_aside = 0, cap = self->heap_len;
    Record **aside = cap ? PyMem_Malloc(cap * sizeof(Record *)) : NULL;
    if (cap && !aside) {
        PyErr_NoMemory();
        return -1;
    }
    int rc = 0;
    while (self->heap_len) {
        Record *r = heap_pop(self);
        if (r->lost) {
            Py_DECREF(r); /* its node went bus-off */
            continue;
        }
        int wait = BT_LT(t, r->queued);
        if (wait == 0)
            wait = BT_LT(t, self->nodes[r->node_index].suspended_until);
        if (wait) {
            aside[n_aside++] = r;
            if (wait < 0) {
                rc = -1;
                break;
            }
            continue;
        }
        *winner = r;
        break;
    }
    for (Py_ssize_t i = 0; i < n_aside; i++) {
        Record *r = aside[i];
        if (rc == 0 && heap_push(self, r) < 0)
            rc = -1;
        Py_DECREF(r);
        if (rc < 0)
            continue;
        bt_t ready_at = r->queued;
        bt_t susp = self->nodes[r->node_index].suspended_until;
        int gt = BT_LT(ready_at, susp);
        if (gt < 0) {
            rc = -1;
            continue;
        }
        if (gt)
            ready_at = susp;
        int earlier = *has_later ? BT_LT(ready_at, *later) : 1;
        if (earlier < 0) {
            rc = -1;
            continue;
        }
        if (earlier) {
            bt_set(later, ready_at);
            *has_later = 1;
        }
    }
    PyMem_Free(aside);
    return rc;
}

/* The next arbitration instant before limit (none: NULL) and its winner, popped from the ready heap; 
 * *winner = NULL when there is none. */
static int plan(Engine *self, const bt_t *limit, int peek, bt_t *when, Record **winner) {
    bt_t t = BT(0);
    bt_set(&t, self->free);
    *winner = NULL;
    for (;;) {
        if (self->n_bus_off && !peek && recover_due(self, t) < 0)
            goto fail;
        Record *front;
        while ((front = rq_front(&self->arrivals))) { /* at t = limit too: a bus-off node loses it */
            int due = BT_LE(front->queued, t);
            if (due < 0)
                goto fail;
            if (!due)
                break;
            Record *r = rq_pop(&self->arrivals);
            int rc;
            if (self->nodes[r->node_index].plain) {
                rc = heap_push(self, r);
                Py_DECREF(r);
            } else
                rc = release(self, r);
            if (rc < 0)
                goto fail;
        }
        if (limit) {
            int stop = BT_LE(*limit, t);
            if (stop < 0)
                goto fail;
            if (stop) {
                bt_clear(&t);
                return 0;
            }
        }
        bt_t later = BT(0);
        int has_later;
        if (pick(self, t, winner, &later, &has_later) < 0) {
            bt_clear(&later);
            goto fail;
        }
        if (*winner) {
            bt_clear(&later);
            *when = t;
            return 0;
        }
        if ((front = rq_front(&self->arrivals))) {
            int earlier = has_later ? BT_LT(front->queued, later) : 1;
            if (earlier < 0) {
                bt_clear(&later);
                goto fail;
            }
            if (earlier) {
                bt_set(&later, front->queued);
                has_later = 1;
            }
        }
        if (!has_later) {
            bt_clear(&t);
            return 0;
        }
        bt_move(&t, later);
    }
fail:
    bt_clear(&t);
    return -1;
}

/* (bus time of the attempt, error bit (a new reference) or NULL) of the next attempt of r. */
static int attempt_bits(Engine *self, Record *r, int consume, bt_t *bits, PyObject **error) {
    *error = NULL;
    if (self->faults == Py_None) {
        bt_set(bits, r->bits);
        return 0;
    }
    PyObject *b = bt_obj(r->bits);
    if (!b)
        return -1;
    PyObject *frame = record_frame(r);
    PyObject *err = frame ? PyObject_CallMethodObjArgs(self->faults, consume ? STR_TAKE : STR_PEEK, r->node, frame, b, NULL)
                          : NULL;
    Py_DECREF(b);
    if (!err)
        return -1;
    if (err == Py_None) {
        Py_DECREF(err);
        bt_set(bits, r->bits);
        return 0;
    }
    PyObject *eb = PyObject_CallMethodOneArg(self->faults, STR_ERROR_FRAME_BITS, err);
    bt_t v;
    if (bt_steal(eb, &v) < 0) {
        Py_DECREF(err);
        return -1;
    }
    bt_move(bits, v);
    *error = err;
    return 0;
}

/* Start the winner's attempt at t (takes the reference of r). */
static int commit(Engine *self, bt_t t, Record *r) {
    for (int i = 0; i < self->n_bus_off; i++) { /* the start of frame ends the run of recessive bits */
        int64_t q;
        if (bt_floordiv_diff(t, self->run_start, RECESSIVE_SEQUENCE_BITS, &q) < 0)
            goto fail;
        self->nodes[self->bus_off[i]].seen += q;
    }
    bt_t bits = BT(0), end;
    PyObject *error;
    if (attempt_bits(self, r, 1, &bits, &error) < 0) {
        bt_clear(&bits);
        goto fail;
    }
    bt_set(&r->start, t);
    r->has_start = 1;
    int rc = bt_add(t, bits, &end);
    bt_clear(&bits);
    if (rc < 0) {
        Py_XDECREF(error);
        goto fail;
    }
    self->cur = r;
    bt_move(&self->cur_end, end);
    Py_XSETREF(self->cur_error, error);
    return 0;
fail:
    heap_push(self, r); /* keep it: the error propagates and the frame stays queued */
    Py_DECREF(r);
    return -1;
}

static int done_append(PyObject *done, Record *r) { return PyList_Append(done, (PyObject *)r); }

/* A FIFO node's oldest frame has left: it offers its next one. */
static int settle(Engine *self, node_t *n) {
    n->head_queued = n->waiting.len > 0;
    if (n->waiting.len) {
        Record *r = rq_pop(&n->waiting);
        int rc = heap_push(self, r);
        Py_DECREF(r);
        return rc;
    }
    return 0;
}

static int seq_order(const void *a, const void *b) {
    int64_t x = (*(Record *const *)a)->seq, y = (*(Record *const *)b)->seq;
    return (x > y) - (x < y);
}

/* The node stops; every frame it still holds is lost (their heap entries are skipped later). */
static int go_bus_off(Engine *self, Record *current, bt_t end, PyObject *done) {
    int k = current->node_index;
    node_t *n = &self->nodes[k];
    n->bus_off = 1;
    n->seen = 0;
    n->plain = 0;
    PyObject *count = PyDict_GetItemWithError(self->bus_offs, n->name);
    if (!count && PyErr_Occurred())
        return -1;
    PyObject *next = PyLong_FromLong(count ? PyLong_AsLong(count) + 1 : 1);
    if (!next || PyDict_SetItem(self->bus_offs, n->name, next) < 0) {
        Py_XDECREF(next);
        return -1;
    }
    Py_DECREF(next);
    Py_ssize_t cap = 1 + self->heap_len + n->waiting.len, m = 0;
    Record **held = PyMem_Malloc(cap * sizeof(Record *));
    if (!held) {
        PyErr_NoMemory();
        return -1;
    }
    held[m++] = current;
    for (Py_ssize_t i = 0; i < self->heap_len; i++)
        if (self->heap[i]->node_index == k && !self->heap[i]->lost)
            held[m++] = self->heap[i];
    for (Py_ssize_t i = 0; i < n->waiting.len; i++)
        held[m++] = n->waiting.a[n->waiting.head + i];
    qsort(held, m, sizeof(Record *), seq_order);
    int rc = 0;
    for (Py_ssize_t i = 0; i < m && rc == 0; i++) {
        mark_lost(held[i], end);
        rc = done_append(done, held[i]);
    }
    PyMem_Free(held);
    rq_clear(&n->waiting);
    n->head_queued = 0;
    self->bus_off[self->n_bus_off++] = k;
    return rc;
}

static int error_frame(Engine *self, Record *r, bt_t end, PyObject *error, PyObject *done) {
    int k = r->node_index;
    node_t *n = &self->nodes[k];
    r->retries++;
    self->error_frames++;
    if (self->on_error != Py_None) {
        PyObject *start = bt_obj(r->start), *stop = bt_obj(end), *ef = NULL;
        if (start && stop && record_frame(r))
            ef = PyObject_CallFunctionObjArgs(self->error_frame_type, n->name, r->frame, start, error, stop, NULL);
        Py_XDECREF(start);
        Py_XDECREF(stop);
        PyObject *res = ef ? PyObject_CallOneArg(self->on_error, ef) : NULL;
        Py_XDECREF(ef);
        if (!res)
            return -1;
        Py_DECREF(res);
        n = &self->nodes[k]; /* the callback may have added nodes */
    }
    n->tec += 8;
    for (int i = 0; i < self->n_nodes; i++)
        if (i != k && !self->nodes[i].bus_off)
            self->nodes[i].rec++;
    self->receivers_counting = 1;
    if (n->tec >= BUS_OFF_LIMIT)
        return go_bus_off(self, r, end, done);
    if (n->retry_limit >= 0 && r->retries > n->retry_limit) {
        mark_lost(r, end);
        if (done_append(done, r) < 0)
            return -1;
        return n->fifo ? settle(self, n) : 0;
    }
    return heap_push(self, r); /* retransmission re-arbitrates */
}

static void receivers_succeeded(Engine *self, int sender) {
    int counting = 0;
    for (int i = 0; i < self->n_nodes; i++) {
        node_t *n = &self->nodes[i];
        if (i != sender && n->rec && !n->bus_off)
            n->rec = n->rec >= PASSIVE_LIMIT ? PASSIVE_LIMIT - 1 : n->rec - 1;
        counting = counting || n->rec > 0;
    }
    self->receivers_counting = counting;
}

/* The attempt under way ends. */
static int finish(Engine *self, PyObject *done) {
    Record *r = self->cur;
    bt_t end = self->cur_end;
    PyObject *error = self->cur_error; /* its reference moves here */
    int k = r->node_index, rc = 0;
    node_t *n = &self->nodes[k];
    self->cur = NULL;
    self->cur_error = NULL;
    self->cur_end = BT(0); /* its reference moves to end */
    bt_t run_start;
    if (bt_sub(end, BT(RECESSIVE_SEQUENCE_BITS), &run_start) < 0) {
        rc = -1;
        goto out;
    }
    bt_set(&self->free, end);
    bt_move(&self->run_start, run_start);
    if (!error) {
        bt_set(&r->end, end);
        r->has_end = 1;
        if (done_append(done, r) < 0 || (n->fifo && settle(self, n) < 0)) {
            rc = -1;
            goto out;
        }
        if (n->tec)
            n->tec--;
        if (self->receivers_counting)
            receivers_succeeded(self, k);
    } else if (error_frame(self, r, end, error, done) < 0) {
        rc = -1;
        goto out;
    }
    n = &self->nodes[k]; /* the callbacks of an error frame may have added nodes */
    if (!n->bus_off && (n->tec >= PASSIVE_LIMIT || n->rec >= PASSIVE_LIMIT)) {
        bt_t until;
        if (bt_add(end, BT(SUSPEND_BITS), &until) < 0)
            rc = -1;
        else
            bt_move(&n->suspended_until, until);
    }
out:
    Py_DECREF(r);
    Py_XDECREF(error);
    bt_clear(&end);
    return rc;
}

static int end_order(Record *a, Record *b, int *before) { /* a.end < b.end */
    int lt = BT_LT(a->end, b->end);
    *before = lt > 0;
    return lt < 0 ? -1 : 0;
}

static PyObject *Engine_advance(Engine *self, PyObject *until_obj) {
    if (!is_time(self, until_obj)) {
        PyErr_Format(self->input_error, "advance() needs an int or Fraction of bit times, got %R", until_obj);
        return NULL;
    }
    bt_t until;
    if (bt_from(until_obj, &until) < 0)
        return NULL;
    int early = BT_LT(until, self->bound);
    if (early) {
        if (early > 0) {
            PyObject *bound = bt_obj(self->bound);
            if (bound)
                PyErr_Format(self->bus_error, "cannot advance to %S: already advanced to %S", until_obj, bound);
            Py_XDECREF(bound);
        }
        bt_clear(&until);
        return NULL;
    }
    PyObject *done = PyList_New(0);
    if (!done)
        goto fail;
    for (;;) {
        if (!self->cur) {
            bt_t when = BT(0);
            Record *winner;
            if (plan(self, &until, 0, &when, &winner) < 0)
                goto fail;
            if (!winner)
                break;
            int rc = commit(self, when, winner);
            bt_clear(&when);
            if (rc < 0)
                goto fail;
        }
        int later = BT_LT(until, self->cur_end);
        if (later < 0)
            goto fail;
        if (later)
            break;
        if (finish(self, done) < 0)
            goto fail;
    }
    if (!self->cur && self->n_bus_off && recover_due(self, until) < 0)
        goto fail;
    bt_set(&self->bound, until);
    if (self->lost.len) { /* frames queued at a bus-off node, given up when they were queued */
        rqueue_t keep = {0};
        int merged = 1; /* sorted whenever there were any, as before */
        while (self->lost.len) {
            Record *r = rq_pop(&self->lost);
            int due = BT_LE(r->end, until);
            int rc = due < 0 ? -1 : due ? done_append(done, r) : rq_push(&keep, r);
            Py_DECREF(r);
            if (rc < 0) {
                rq_free(&keep);
                goto fail;
            }
        }
        rq_free(&self->lost);
        self->lost = keep;
        if (merged) { /* a stable insertion sort by end, as list.sort(key=end) */
            Py_ssize_t n = PyList_GET_SIZE(done);
            PyObject **items = ((PyListObject *)done)->ob_item;
            for (Py_ssize_t i = 1; i < n; i++) {
                PyObject *x = items[i];
                Py_ssize_t j = i;
                while (j > 0) {
                    int before;
                    if (end_order((Record *)x, (Record *)items[j - 1], &before) < 0)
                        goto fail;
                    if (!before)
                        break;
                    items[j] = items[j - 1];
                    j--;
                }
                items[j] = x;
            }
        }
    }
    bt_clear(&until);
    return done;
fail:
    Py_XDECREF(done);
    bt_clear(&until);
    return NULL;
}

/* min(*best, v) into *best (keeps the first of equals). */
static int keep_min(bt_t *best, int *has, bt_t v) {
    int lt = *has ? BT_LT(v, *best) : 1;
    if (lt < 0)
        return -1;
    if (lt) {
        bt_set(best, v);
        *has = 1;
    }
    return 0;
}

static PyObject *Engine_next_event_time(Engine *self, PyObject *unused) {
    if (self->cur)
        return bt_obj(self->cur_end);
    bt_t best = BT(0), when = BT(0), bits = BT(0), t = BT(0);
    int has = 0;
    Record *winner;
    PyObject *error = NULL;
    if (plan(self, NULL, 1, &when, &winner) < 0)
        return NULL;
    if (winner) {
        int rc = heap_push(self, winner);
        Py_DECREF(winner);
        if (rc < 0 || attempt_bits(self, winner, 0, &bits, &error) < 0 || bt_add(when, bits, &t) < 0 ||
            keep_min(&best, &has, t) < 0)
            goto fail;
        Py_CLEAR(error);
    }
    for (int i = 0; i < self->n_bus_off; i++) {
        bt_t recovery;
        if (recovery_time(self, &self->nodes[self->bus_off[i]], &recovery) < 0)
            goto fail;
        int take = winner ? BT_LE(recovery, when) : 1;
        if (take < 0 || (take && keep_min(&best, &has, recovery) < 0)) {
            bt_clear(&recovery);
            goto fail;
        }
        bt_clear(&recovery);
    }
    for (Py_ssize_t i = 0; i < self->lost.len; i++)
        if (keep_min(&best, &has, self->lost.a[self->lost.head + i]->end) < 0)
            goto fail;
    PyObject *out = has ? bt_obj(best) : (Py_INCREF(Py_None), Py_None);
    bt_clear(&best);
    bt_clear(&when);
    bt_clear(&bits);
    bt_clear(&t);
    return out;
fail:
    bt_clear(&best);
    bt_clear(&when);
    bt_clear(&bits);
    bt_clear(&t);
    Py_XDECREF(error);
    return NULL;
}

static PyMethodDef Engine_methods[] = {
    {"queue", (PyCFunction)(void (*)(void))Engine_queue, METH_FASTCALL | METH_KEYWORDS,
     "queue(node, frame, at, tag=None, *, length='exact') -> FrameRecord"},
    {"advance", (PyCFunction)Engine_advance, METH_O, "advance(until) -> the frames finished by then, in end order"},
    {"next_event_time", (PyCFunction)Engine_next_event_time, METH_NOARGS,
     "next_event_time() -> when advance() would next finish something (None: nothing will happen)"},
    {"_add_node", (PyCFunction)Engine_add_node, METH_VARARGS, "_add_node(name, fifo, retry_limit or -1)"},
    {"_counters", (PyCFunction)Engine_counters, METH_O, "_counters(name) -> (tec, rec, bus_off)"},
    {"_node_names", (PyCFunction)Engine_node_names, METH_NOARGS, "_node_names() -> the nodes in the order added"},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef Engine_members[] = {
    {"timing", T_OBJECT, offsetof(Engine, timing), READONLY, "the bus's BitTiming"},
    {"faults", T_OBJECT, offsetof(Engine, faults), 0, "the FaultModel, or None"},
    {"on_error", T_OBJECT, offsetof(Engine, on_error), 0, "called with every ErrorFrame, or None"},
    {"error_frames", T_LONG, offsetof(Engine, error_frames), READONLY, "error frames so far"},
    {"bus_offs", T_OBJECT, offsetof(Engine, bus_offs), READONLY, "how often each node went bus-off"},
    {NULL},
};

static PyGetSetDef Engine_getset[] = {
    {"backlog", (getter)Engine_get_backlog, NULL, "frames queued and not yet finished (delivered or lost)", NULL},
    {NULL},
};

static PyTypeObject EngineType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "canhil._core.Engine",
    .tp_doc = PyDoc_STR("The arbitration engine of canhil.bus.engine.BusEngine (which documents it)."),
    .tp_basicsize = sizeof(Engine),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE | Py_TPFLAGS_HAVE_GC,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Engine_init,
    .tp_dealloc = (destructor)Engine_dealloc,
    .tp_traverse = (traverseproc)Engine_traverse,
    .tp_clear = (inquiry)Engine_clear,
    .tp_methods = Engine_methods,
    .tp_members = Engine_members,
    .tp_getset = Engine_getset,
};

/* -- the restbus's release schedule -------------------------------------------------------------------------
 * Releases of periodic messages at offset + k·period (+ a seeded jitter), and their seeded random payloads,
 * queued into the engine without a Python object per release. The random stream is Python's own: the same
 * Mersenne Twister (MT19937, as CPython's random module implements it) continues from the state of the
 * random.Random the restbus seeded, and draws as random.Random.randbytes and randrange do, in the same order,
 * so a run gives the payloads and jitter it gave in Python.
 */

#define MT_N 624
#define MT_M 397

typedef struct {
    uint32_t mt[MT_N];
    int index;
} mt_t;

static uint32_t mt_next(mt_t *s) { /* genrand_uint32 of CPython's _randommodule.c */
    static const uint32_t mag01[2] = {0x0u, 0x9908b0dfu};
    uint32_t *mt = s->mt, y;
    if (s->index >= MT_N) {
        int kk;
        for (kk = 0; kk < MT_N - MT_M; kk++) {
            y = (mt[kk] & 0x80000000u) | (mt[kk + 1] & 0x7fffffffu);
            mt[kk] = mt[kk + MT_M] ^ (y >> 1) ^ mag01[y & 0x1u];
        }
        for (; kk < MT_N - 1; kk++) {
            y = (mt[kk] & 0x80000000u) | (mt[kk + 1] & 0x7fffffffu);
            mt[kk] = mt[kk + (MT_M - MT_N)] ^ (y >> 1) ^ mag01[y & 0x1u];
        }
        y = (mt[MT_N - 1] & 0x80000000u) | (mt[0] & 0x7fffffffu);
        mt[MT_N - 1] = mt[MT_M - 1] ^ (y >> 1) ^ mag01[y & 0x1u];
        s->index = 0;
    }
    y = mt[s->index++];
    y ^= (y >> 11);
    y ^= (y << 7) & 0x9d2c5680u;
    y ^= (y << 15) & 0xefc60000u;
    y ^= (y >> 18);
    return y;
}

/* random.Random.randbytes(n) = getrandbits(8n).to_bytes(n, "little"): 32-bit words, least significant first,
 * the last one shifted down to the bits it needs. */
static void mt_bytes(mt_t *s, uint8_t *out, int n) {
    int i = 0;
    for (; n - i >= 4; i += 4) {
        uint32_t w = mt_next(s);
        out[i] = (uint8_t)w;
        out[i + 1] = (uint8_t)(w >> 8);
        out[i + 2] = (uint8_t)(w >> 16);
        out[i + 3] = (uint8_t)(w >> 24);
    }
    if (i < n) {
        uint32_t w = mt_next(s) >> (32 - 8 * (n - i));
        for (int j = 0; i + j < n; j++)
            out[i + j] = (uint8_t)(w >> (8 * j));
    }
}

/* random.Random.randrange(n) for 1 <= n < 2**64: getrandbits(n.bit_length()) until below n. */
static uint64_t mt_below(mt_t *s, uint64_t n) {
    int k = 64 - __builtin_clzll(n);
    for (;;) {
        uint64_t r;
        if (k <= 32)
            r = mt_next(s) >> (32 - k);
        else {
            r = mt_next(s);
            r |= (uint64_t)(mt_next(s) >> (64 - k)) << 32;
        }
        if (r < n)
            return r;
    }
}

typedef struct {
    bt_t time;
    int i;
    int64_t k;
} release_t;

typedef struct {
    bt_t offset, period;
    uint64_t jitter; /* releases are late by randrange(jitter) bits when > 0 */
    PyObject *frame; /* the message's frame with zero bytes */
    PyObject *name, *node;
    uint32_t can_id;
    int extended, n;
    bt_t bits; /* charged length when the payload does not change */
    uint64_t key;
} periodic_t;

typedef struct {
    PyObject_HEAD
    int n;
    periodic_t *m;
    int fresh; /* a fresh random payload per release */
    PyObject *fraction_type;
    mt_t rng;
    release_t *heap; /* one pending release per message, by (time, message index) */
    int heap_len;
    Engine *engine; /* the engine node_of was resolved for */
    int *node_of;   /* message index -> node index in that engine */
} Schedule;

static int rel_before(const release_t *a, const release_t *b, int *before) {
    if (!a->time.o && !b->time.o) {
        *before = a->time.i < b->time.i || (a->time.i == b->time.i && a->i < b->i);
        return 0;
    }
    int lt = BT_LT(a->time, b->time);
    if (lt < 0)
        return -1;
    if (lt) {
        *before = 1;
        return 0;
    }
    int gt = BT_LT(b->time, a->time);
    if (gt < 0)
        return -1;
    *before = !gt && a->i < b->i;
    return 0;
}

static int sched_push(Schedule *s, release_t r) {
    Py_ssize_t i = s->heap_len++;
    while (i > 0) {
        Py_ssize_t parent = (i - 1) / 2;
        int before;
        if (rel_before(&r, &s->heap[parent], &before) < 0)
            return -1;
        if (!before)
            break;
        s->heap[i] = s->heap[parent];
        i = parent;
    }
    s->heap[i] = r;
    return 0;
}

static int sched_pop(Schedule *s, release_t *out) {
    release_t *h = s->heap;
    *out = h[0];
    release_t last = h[--s->heap_len];
    Py_ssize_t n = s->heap_len, i = 0;
    if (!n)
        return 0;
    for (;;) {
        Py_ssize_t child = 2 * i + 1;
        int before;
        if (child >= n)
            break;
        if (child + 1 < n) {
            if (rel_before(&h[child + 1], &h[child], &before) < 0)
                return -1;
            child += before;
        }
        if (rel_before(&h[child], &last, &before) < 0)
            return -1;
        if (!before)
            break;
        h[i] = h[child];
        i = child;
    }
    h[i] = last;
    return 0;
}

/* A Fraction that is whole becomes an int, so the engine stays on its integer path. */
static int bt_whole(bt_t *v) {
    if (!v->o || PyLong_CheckExact(v->o))
        return 0;
    PyObject *den = PyObject_GetAttrString(v->o, "denominator");
    if (!den)
        return -1;
    int one = PyLong_Check(den) && PyLong_AsLong(den) == 1;
    Py_DECREF(den);
    if (!one)
        return 0;
    bt_t whole;
    if (bt_steal(PyObject_GetAttrString(v->o, "numerator"), &whole) < 0)
        return -1;
    bt_move(v, whole);
    return 0;
}

/* Release k of message i: offset + k·period, then its jitter drawn (computed from k: no drift). */
static int schedule_release(Schedule *s, int i, int64_t k) {
    periodic_t *m = &s->m[i];
    bt_t t;
    int64_t kp;
    if (!m->period.o && !__builtin_mul_overflow(k, m->period.i, &kp)) {
        if (bt_add(m->offset, BT(kp), &t) < 0)
            return -1;
    } else {
        PyObject *kk = PyLong_FromLongLong(k), *p = bt_obj(m->period), *prod = NULL;
        if (kk && p)
            prod = PyNumber_Multiply(kk, p);
        Py_XDECREF(kk);
        Py_XDECREF(p);
        bt_t kpb;
        if (bt_steal(prod, &kpb) < 0)
            return -1;
        int rc = bt_add(m->offset, kpb, &t);
        bt_clear(&kpb);
        if (rc < 0)
            return -1;
    }
    if (m->jitter) {
        uint64_t j = mt_below(&s->rng, m->jitter);
        bt_t late;
        int rc = bt_add(t, BT((int64_t)j), &late);
        bt_clear(&t);
        if (rc < 0)
            return -1;
        t = late;
    }
    if (bt_whole(&t) < 0 || sched_push(s, (release_t){t, i, k}) < 0) {
        bt_clear(&t);
        return -1;
    }
    return 0;
}

static int Schedule_traverse(Schedule *self, visitproc visit, void *arg) {
    Py_VISIT(self->fraction_type);
    Py_VISIT(self->engine);
    for (int i = 0; i < self->n; i++) {
        Py_VISIT(self->m[i].frame);
        Py_VISIT(self->m[i].name);
        Py_VISIT(self->m[i].node);
    }
    return 0;
}

static int Schedule_clear(Schedule *self) {
    Py_CLEAR(self->fraction_type);
    Py_CLEAR(self->engine);
    for (int i = 0; i < self->n; i++) {
        Py_CLEAR(self->m[i].frame);
        Py_CLEAR(self->m[i].name);
        Py_CLEAR(self->m[i].node);
    }
    return 0;
}

static void Schedule_dealloc(Schedule *self) {
    PyObject_GC_UnTrack(self);
    Schedule_clear(self);
    for (int i = 0; i < self->n; i++) {
        bt_clear(&self->m[i].offset);
        bt_clear(&self->m[i].period);
        bt_clear(&self->m[i].bits);
    }
    for (int i = 0; i < self->heap_len; i++)
        bt_clear(&self->heap[i].time);
    PyMem_Free(self->m);
    PyMem_Free(self->heap);
    PyMem_Free(self->node_of);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Schedule_init(Schedule *self, PyObject *args, PyObject *kwargs) {
    static char *names[] = {"messages", "fresh", "rng_state", NULL};
    PyObject *messages, *state;
    int fresh;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OpO:Schedule", names, &messages, &fresh, &state))
        return -1;
    if (self->m) {
        PyErr_SetString(PyExc_RuntimeError, "a schedule is initialised once");
        return -1;
    }
    PyObject *seq = PySequence_Fast(messages, "messages must be a sequence");
    if (!seq)
        return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    self->m = PyMem_Calloc(n ? n : 1, sizeof(periodic_t));
    self->heap = PyMem_Calloc(n ? n : 1, sizeof(release_t));
    self->node_of = PyMem_Calloc(n ? n : 1, sizeof(int));
    if (!self->m || !self->heap || !self->node_of) {
        Py_DECREF(seq);
        PyErr_NoMemory();
        return -1;
    }
    self->fresh = fresh;
    /* each message: (name, node, frame, offset, period, jitter bound, bits or None) */
    for (Py_ssize_t i = 0; i < n; i++) {
        periodic_t *m = &self->m[i];
        PyObject *name, *node, *frame, *offset, *period, *bits;
        unsigned long long jitter;
        PyObject *item = PySequence_Fast_GET_ITEM(seq, i);
        if (!PyTuple_Check(item)) {
            PyErr_SetString(PyExc_TypeError, "a Schedule message is a tuple");
            goto fail;
        }
        if (!PyArg_ParseTuple(item, "UUOOOKO:Schedule message", &name, &node, &frame, &offset, &period, &jitter,
                              &bits))
            goto fail;
        self->n = (int)i + 1;
        Py_INCREF(name);
        m->name = name;
        Py_INCREF(node);
        m->node = node;
        Py_INCREF(frame);
        m->frame = frame;
        m->jitter = jitter;
        frame_t f;
        if (read_frame(frame, &f) < 0)
            goto fail;
        Py_DECREF(f.data_obj);
        m->can_id = f.can_id;
        m->extended = f.extended;
        m->n = (int)f.n;
        m->key = arbitration_key(f.can_id, f.extended, 0);
        if (bt_from(offset, &m->offset) < 0 || bt_from(period, &m->period) < 0 ||
            (bits != Py_None && bt_from(bits, &m->bits) < 0))
            goto fail;
    }
    Py_CLEAR(seq);
    /* the Mersenne Twister's state as random.Random.getstate()[1] gives it: 624 words and the index */
    PyObject *words = PySequence_Fast(state, "rng state must be a sequence");
    if (!words)
        return -1;
    if (PySequence_Fast_GET_SIZE(words) != MT_N + 1) {
        Py_DECREF(words);
        PyErr_SetString(PyExc_ValueError, "rng state must hold 625 numbers");
        return -1;
    }
    for (int i = 0; i <= MT_N; i++) {
        unsigned long w = PyLong_AsUnsignedLong(PySequence_Fast_GET_ITEM(words, i));
        if (w == (unsigned long)-1 && PyErr_Occurred()) {
            Py_DECREF(words);
            return -1;
        }
        if (i < MT_N)
            self->rng.mt[i] = (uint32_t)w;
        else
            self->rng.index = (int)w;
    }
    Py_DECREF(words);
    for (int i = 0; i < self->n; i++)
        if (schedule_release(self, i, 0) < 0)
            return -1;
    return 0;
fail:
    Py_XDECREF(seq);
    return -1;
}

/* Pop the next release due by until (*got = 0: none), schedule the message's next one and draw its payload. */
static int next_due(Schedule *self, bt_t until, release_t *rel, uint8_t *payload, int *got) {
    *got = 0;
    if (!self->heap_len)
        return 0;
    int due = BT_LE(self->heap[0].time, until);
    if (due <= 0)
        return due;
    if (sched_pop(self, rel) < 0)
        return -1;
    if (schedule_release(self, rel->i, rel->k + 1) < 0) { /* the jitter of the next release comes first */
        bt_clear(&rel->time);
        return -1;
    }
    if (self->fresh)
        mt_bytes(&self->rng, payload, self->m[rel->i].n);
    *got = 1;
    return 0;
}

static PyObject *payload_frame(Schedule *self, periodic_t *m, const uint8_t *payload);

/* take(until) -> [(time, message index, frame)]: the releases due by until, in time order (ties: message
 * order). */
static PyObject *Schedule_take(Schedule *self, PyObject *until_obj) {
    bt_t until;
    if (bt_from(until_obj, &until) < 0)
        return NULL;
    PyObject *out = PyList_New(0);
    while (out) {
        release_t rel;
        uint8_t payload[8];
        int got;
        if (next_due(self, until, &rel, payload, &got) < 0) {
            Py_CLEAR(out);
            break;
        }
        if (!got)
            break;
        periodic_t *m = &self->m[rel.i];
        PyObject *frame = self->fresh ? payload_frame(self, m, payload) : (Py_INCREF(m->frame), m->frame);
        PyObject *t = bt_obj(rel.time), *item = frame && t ? Py_BuildValue("(OiO)", t, rel.i, frame) : NULL;
        Py_XDECREF(frame);
        Py_XDECREF(t);
        bt_clear(&rel.time);
        if (!item || PyList_Append(out, item) < 0)
            Py_CLEAR(out);
        Py_XDECREF(item);
    }
    bt_clear(&until);
    return out;
}

static PyObject *Schedule_next_time(Schedule *self, PyObject *unused) {
    if (!self->heap_len)
        Py_RETURN_NONE;
    return bt_obj(self->heap[0].time);
}

static PyObject *Schedule_rng_state(Schedule *self, PyObject *unused) {
    PyObject *out = PyTuple_New(MT_N + 1);
    for (int i = 0; out && i <= MT_N; i++) {
        PyObject *w = PyLong_FromUnsignedLong(i < MT_N ? self->rng.mt[i] : (unsigned long)self->rng.index);
        if (!w)
            Py_CLEAR(out);
        else
            PyTuple_SET_ITEM(out, i, w);
    }
    return out;
}

static PyObject *payload_frame(Schedule *self, periodic_t *m, const uint8_t *payload) {
    PyObject *data = PyBytes_FromStringAndSize((const char *)payload, m->n);
    PyObject *frame = data ? PyObject_CallMethodOneArg(m->frame, STR_WITH_DATA, data) : NULL;
    Py_XDECREF(data);
    return frame;
}

/* queue_into(engine, until) -> releases queued: the releases due by until, queued at their nodes (each
 * record's tag is its message's name). */
static PyObject *Schedule_queue_into(Schedule *self, PyObject *args) {
    Engine *e;
    PyObject *until_obj;
    if (!PyArg_ParseTuple(args, "O!O:queue_into", &EngineType, &e, &until_obj))
        return NULL;
    if (self->engine != e) { /* resolve the nodes once per engine */
        for (int i = 0; i < self->n; i++)
            if ((self->node_of[i] = engine_node(e, self->m[i].node)) < 0)
                return NULL;
        Py_INCREF(e);
        Py_XSETREF(self->engine, e);
    }
    bt_t until;
    if (bt_from(until_obj, &until) < 0)
        return NULL;
    long queued = 0;
    for (;;) {
        release_t rel;
        uint8_t payload[8];
        int got;
        if (next_due(self, until, &rel, payload, &got) < 0)
            goto fail;
        if (!got)
            break;
        periodic_t *m = &self->m[rel.i];
        bt_t bits = BT(0);
        Record *r;
        if (check_order(e, rel.time) < 0) {
            bt_clear(&rel.time);
            goto fail;
        }
        if (self->fresh) {
            frame_t f = {m->can_id, m->extended, 0, m->n, payload, m->n, NULL};
            bits = BT(exact_length(&f));
            r = record_new(e, self->node_of[rel.i], NULL, m->name, bits, m->key);
            if (r) {
                Py_INCREF(m->frame);
                r->lazy = m->frame; /* the frame is built from its zero-byte frame when someone asks */
                memcpy(r->payload, payload, m->n);
                r->payload_n = (uint8_t)m->n;
            }
        } else
            r = record_new(e, self->node_of[rel.i], m->frame, m->name, bt_copy(m->bits), m->key);
        if (!r) {
            bt_clear(&rel.time);
            goto fail;
        }
        int rc = engine_push(e, r, rel.time);
        bt_clear(&rel.time);
        Py_DECREF(r);
        if (rc < 0)
            goto fail;
        queued++;
    }
    bt_clear(&until);
    return PyLong_FromLong(queued);
fail:
    bt_clear(&until);
    return NULL;
}

static PyMethodDef Schedule_methods[] = {
    {"take", (PyCFunction)Schedule_take, METH_O,
     "take(until) -> [(time, message index, frame)] of the releases due by until, in time order"},
    {"queue_into", (PyCFunction)Schedule_queue_into, METH_VARARGS,
     "queue_into(engine, until) -> how many releases due by until were queued in the engine"},
    {"next_time", (PyCFunction)Schedule_next_time, METH_NOARGS, "next_time() -> the next release's time, or None"},
    {"rng_state", (PyCFunction)Schedule_rng_state, METH_NOARGS,
     "rng_state() -> the random stream's state, as random.Random.getstate()[1]"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject ScheduleType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "canhil._core.Schedule",
    .tp_doc = PyDoc_STR("Schedule(messages, fresh, rng_state): the release schedule of canhil.bus.restbus.Restbus "
                        "(which documents it)."),
    .tp_basicsize = sizeof(Schedule),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Schedule_init,
    .tp_dealloc = (destructor)Schedule_dealloc,
    .tp_traverse = (traverseproc)Schedule_traverse,
    .tp_clear = (inquiry)Schedule_clear,
    .tp_methods = Schedule_methods,
};

/* -- bus statistics ------------------------------------------------------------------------------------------
 * The accumulators of canhil.bus.stats (which documents them): response times (exact count, total, min, max
 * and an HDR histogram of fixed-size blocks) and busy bits per load window, and the monitor's loop over the
 * finished frames, so the statistics of a frame cost no Python call. Values are ints or Fractions, with the
 * bit-time arithmetic above.
 */

#define HIST_EXACT 2048
#define HIST_PER_OCTAVE 1024
#define HIST_SHIFTS 64

typedef struct {
    PyObject_HEAD
    Py_ssize_t count;
    bt_t total, min, max;
    uint64_t *blocks[HIST_SHIFTS]; /* shift (0: exact values) -> counts */
} Response;

static PyObject *CEIL; /* math.ceil */

static int Response_init(Response *self, PyObject *args, PyObject *kwargs) {
    if (!PyArg_ParseTuple(args, ":Response"))
        return -1;
    return 0;
}

static void Response_dealloc(Response *self) {
    bt_clear(&self->total);
    bt_clear(&self->min);
    bt_clear(&self->max);
    for (int s = 0; s < HIST_SHIFTS; s++)
        PyMem_Free(self->blocks[s]);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int hist_add(Response *self, int64_t v) {
    int shift = 64 - (v ? __builtin_clzll((uint64_t)v) : 64) - 11;
    int64_t i;
    if (shift <= 0) {
        shift = 0;
        i = v;
    } else
        i = (v >> shift) - HIST_PER_OCTAVE;
    uint64_t *counts = self->blocks[shift];
    if (!counts) {
        counts = self->blocks[shift] = PyMem_Calloc(shift ? HIST_PER_OCTAVE : HIST_EXACT, sizeof(uint64_t));
        if (!counts) {
            PyErr_NoMemory();
            return -1;
        }
    }
    counts[i]++;
    return 0;
}

/* One value of ticks (>= 0, checked by the caller); Fractions are binned by their ceiling, which must fit 63
 * bits (292 years of nanoseconds), else nothing is counted. */
static int response_add(Response *self, bt_t v) {
    int64_t bin = v.i;
    if (v.o) {
        PyObject *c = PyLong_CheckExact(v.o) ? (Py_INCREF(v.o), v.o) : PyObject_CallOneArg(CEIL, v.o);
        if (!c)
            return -1;
        bin = PyLong_AsLongLong(c);
        Py_DECREF(c);
        if (bin == -1 && PyErr_Occurred())
            return -1;
    }
    bt_t total;
    if (bt_add(self->total, v, &total) < 0)
        return -1;
    int lt = self->count ? BT_LT(v, self->min) : 1, gt = lt < 0 ? -1 : self->count ? BT_LT(self->max, v) : 1;
    if (gt < 0 || hist_add(self, bin) < 0) {
        bt_clear(&total);
        return -1;
    }
    bt_move(&self->total, total);
    if (lt)
        bt_set(&self->min, v);
    if (gt)
        bt_set(&self->max, v);
    self->count++;
    return 0;
}

static PyObject *Response_add(Response *self, PyObject *ticks) { /* the Python class refuses negative values */
    bt_t v;
    if (bt_from(ticks, &v) < 0)
        return NULL;
    int rc = response_add(self, v);
    bt_clear(&v);
    if (rc < 0)
        return NULL;
    Py_RETURN_NONE;
}

static PyObject *Response_get_total(Response *s, void *c) { return bt_obj(s->total); }
static PyObject *Response_get_min(Response *s, void *c) { return get_bt(&s->min, s->count > 0); }
static PyObject *Response_get_max(Response *s, void *c) { return get_bt(&s->max, s->count > 0); }

static PyObject *Response_get_bins(Response *s, void *c) {
    Py_ssize_t n = 0;
    for (int k = 0; k < HIST_SHIFTS; k++)
        if (s->blocks[k])
            n += k ? HIST_PER_OCTAVE : HIST_EXACT;
    return PyLong_FromSsize_t(n);
}

/* [(count, largest value of the bin)] of every non-empty bin, in value order. */
static PyObject *Response_upper_edges(Response *self, PyObject *unused) {
    PyObject *out = PyList_New(0);
    for (int shift = 0; out && shift < HIST_SHIFTS; shift++) {
        uint64_t *counts = self->blocks[shift];
        int size = shift ? HIST_PER_OCTAVE : HIST_EXACT;
        for (int i = 0; counts && out && i < size; i++) {
            if (!counts[i])
                continue;
            PyObject *upper;
            if (shift == 0)
                upper = PyLong_FromLong(i);
            else { /* ((i + 1024 + 1) << shift) - 1, in Python ints: it may not fit 64 bits */
                PyObject *base = PyLong_FromLong(i + HIST_PER_OCTAVE + 1), *sh = PyLong_FromLong(shift);
                PyObject *big = base && sh ? PyNumber_Lshift(base, sh) : NULL, *one = PyLong_FromLong(1);
                upper = big && one ? PyNumber_Subtract(big, one) : NULL;
                Py_XDECREF(base);
                Py_XDECREF(sh);
                Py_XDECREF(big);
                Py_XDECREF(one);
            }
            PyObject *item = upper ? Py_BuildValue("(KO)", (unsigned long long)counts[i], upper) : NULL;
            Py_XDECREF(upper);
            if (!item || PyList_Append(out, item) < 0)
                Py_CLEAR(out);
            Py_XDECREF(item);
        }
    }
    return out;
}

static PyMethodDef Response_methods[] = {
    {"_add", (PyCFunction)Response_add, METH_O, "_add(ticks): one value (an int or Fraction >= 0)"},
    {"_upper_edges", (PyCFunction)Response_upper_edges, METH_NOARGS,
     "_upper_edges() -> [(count, largest value of the bin)] of every non-empty bin, in value order"},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef Response_members[] = {
    {"count", T_PYSSIZET, offsetof(Response, count), READONLY, "values added"},
    {NULL},
};

static PyGetSetDef Response_getset[] = {
    {"total", (getter)Response_get_total, NULL, "sum of the values", NULL},
    {"min", (getter)Response_get_min, NULL, "smallest value (None when empty)", NULL},
    {"max", (getter)Response_get_max, NULL, "largest value (None when empty)", NULL},
    {"_bins", (getter)Response_get_bins, NULL, "histogram bins allocated", NULL},
    {NULL},
};

static PyTypeObject ResponseType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "canhil._core.Response",
    .tp_doc = PyDoc_STR("The accumulator of canhil.bus.stats.ResponseStats (which documents it)."),
    .tp_basicsize = sizeof(Response),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Response_init,
    .tp_dealloc = (destructor)Response_dealloc,
    .tp_methods = Response_methods,
    .tp_members = Response_members,
    .tp_getset = Response_getset,
};

typedef struct {
    PyObject_HEAD
    bt_t window, busy;
    PyObject *windows; /* window index -> busy bits, only the windows that saw traffic */
} Load;

static int Load_init(Load *self, PyObject *args, PyObject *kwargs) {
    PyObject *window;
    if (!PyArg_ParseTuple(args, "O:Load", &window))
        return -1;
    bt_t w;
    if (bt_from(window, &w) < 0)
        return -1;
    bt_move(&self->window, w);
    if (!self->windows && !(self->windows = PyDict_New()))
        return -1;
    return 0;
}

static int Load_traverse(Load *self, visitproc visit, void *arg) {
    Py_VISIT(self->windows);
    return 0;
}

static int Load_clear(Load *self) {
    Py_CLEAR(self->windows);
    return 0;
}

static void Load_dealloc(Load *self) {
    PyObject_GC_UnTrack(self);
    Load_clear(self);
    bt_clear(&self->window);
    bt_clear(&self->busy);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* windows[i] += v */
static int window_add(Load *self, int64_t i, bt_t v) {
    PyObject *key = PyLong_FromLongLong(i);
    if (!key)
        return -1;
    PyObject *old = PyDict_GetItemWithError(self->windows, key);
    bt_t sum, before = BT(0);
    int rc = -1;
    if ((old || !PyErr_Occurred()) && (!old || bt_from(old, &before) == 0)) {
        if (bt_add(before, v, &sum) == 0) {
            PyObject *value = bt_obj(sum);
            rc = value ? PyDict_SetItem(self->windows, key, value) : -1;
            Py_XDECREF(value);
            bt_clear(&sum);
        }
        bt_clear(&before);
    }
    Py_DECREF(key);
    return rc;
}

/* The bus was busy from start to end: split at the window boundaries. */
static int load_add(Load *self, bt_t start, bt_t end) {
    bt_t d, busy, w = self->window;
    if (bt_sub(end, start, &d) < 0)
        return -1;
    int rc = bt_add(self->busy, d, &busy);
    bt_clear(&d);
    if (rc < 0)
        return -1;
    bt_move(&self->busy, busy);
    if (!start.o && !end.o && !w.o && w.i > 0) { /* whole bit times: the usual case */
        int64_t i = start.i / w.i - (start.i % w.i != 0 && start.i < 0), s = start.i;
        for (;;) {
            int64_t boundary = (i + 1) * w.i, part_end = end.i <= boundary ? end.i : boundary;
            if (window_add(self, i, BT(part_end - s)) < 0)
                return -1;
            if (end.i <= boundary)
                return 0;
            s = boundary;
            i++;
        }
    }
    PyObject *so = bt_obj(start), *wo = bt_obj(w), *q = so && wo ? PyNumber_FloorDivide(so, wo) : NULL;
    PyObject *qi = q ? PyNumber_Long(q) : NULL;
    Py_XDECREF(so);
    Py_XDECREF(wo);
    Py_XDECREF(q);
    if (!qi)
        return -1;
    long long i = PyLong_AsLongLong(qi);
    Py_DECREF(qi);
    if (i == -1 && PyErr_Occurred())
        return -1;
    bt_t s = bt_copy(start);
    for (;;) {
        PyObject *n = PyLong_FromLongLong(i + 1), *wo2 = bt_obj(w), *b = n && wo2 ? PyNumber_Multiply(n, wo2) : NULL;
        Py_XDECREF(n);
        Py_XDECREF(wo2);
        bt_t boundary, part;
        if (bt_steal(b, &boundary) < 0)
            goto fail;
        int inside = BT_LE(end, boundary);
        if (inside < 0 || bt_sub(inside ? end : boundary, s, &part) < 0) {
            bt_clear(&boundary);
            goto fail;
        }
        rc = window_add(self, i, part);
        bt_clear(&part);
        if (rc < 0 || inside) {
            bt_clear(&boundary);
            bt_clear(&s);
            return rc;
        }
        bt_move(&s, boundary);
        i++;
    }
fail:
    bt_clear(&s);
    return -1;
}

static PyObject *Load_add(Load *self, PyObject *args) {
    PyObject *start_obj, *end_obj;
    if (!PyArg_ParseTuple(args, "OO:add", &start_obj, &end_obj))
        return NULL;
    bt_t start, end = BT(0);
    if (bt_from(start_obj, &start) < 0)
        return NULL;
    int rc = bt_from(end_obj, &end) < 0 ? -1 : load_add(self, start, end);
    bt_clear(&start);
    bt_clear(&end);
    if (rc < 0)
        return NULL;
    Py_RETURN_NONE;
}

static PyObject *Load_get_window(Load *s, void *c) { return bt_obj(s->window); }
static PyObject *Load_get_busy(Load *s, void *c) { return bt_obj(s->busy); }
static PyObject *Load_get_windows(Load *s, void *c) {
    Py_XINCREF(s->windows);
    return s->windows;
}

static PyMethodDef Load_methods[] = {
    {"add", (PyCFunction)Load_add, METH_VARARGS, "add(start, end): the bus was busy from start to end (ticks)"},
    {NULL, NULL, 0, NULL},
};

static PyGetSetDef Load_getset[] = {
    {"window_bits", (getter)Load_get_window, NULL, "the window, in ticks", NULL},
    {"busy", (getter)Load_get_busy, NULL, "busy ticks in all", NULL},
    {"_windows", (getter)Load_get_windows, NULL, "window index -> busy ticks, the windows that saw traffic", NULL},
    {NULL},
};

static PyTypeObject LoadType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "canhil._core.Load",
    .tp_doc = PyDoc_STR("The accumulator of canhil.bus.stats.LoadMeter (which documents it)."),
    .tp_basicsize = sizeof(Load),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE | Py_TPFLAGS_HAVE_GC,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Load_init,
    .tp_dealloc = (destructor)Load_dealloc,
    .tp_traverse = (traverseproc)Load_traverse,
    .tp_clear = (inquiry)Load_clear,
    .tp_methods = Load_methods,
    .tp_getset = Load_getset,
};

static PyObject *STR_MESSAGES, *STR_LOAD, *STR_COUNTER, *STR_COUNTS, *STR_RESPONSE, *STR_LOST, *STR_MESSAGE_FOR,
    *STR_DATA_KIND, *STR_REMOTE_KIND, *STR_NAME;

/* The statistics of the message a record's tag names: the tag itself or its name, if a string (a new reference;
 * NULL without an error when the monitor has none under that name yet, or the tag names none). */
static PyObject *message_stats(PyObject *messages, PyObject *tag) {
    PyObject *name = tag;
    if (!PyUnicode_Check(tag)) {
        name = PyObject_GetAttr(tag, STR_NAME);
        if (!name) {
            if (PyErr_ExceptionMatches(PyExc_AttributeError))
                PyErr_Clear();
            return NULL;
        }
        if (!PyUnicode_Check(name)) {
            Py_DECREF(name);
            return NULL;
        }
    } else
        Py_INCREF(name);
    PyObject *stats = PyDict_GetItemWithError(messages, name);
    Py_DECREF(name);
    Py_XINCREF(stats);
    return stats;
}

static int count_kind(PyObject *counts, PyObject *kind, long n) {
    if (!n)
        return 0;
    PyObject *old = PyDict_GetItemWithError(counts, kind);
    if (!old)
        return PyErr_Occurred() ? -1 : (PyErr_Format(PyExc_KeyError, "%R", kind), -1);
    long v = PyLong_AsLong(old);
    if (v == -1 && PyErr_Occurred())
        return -1;
    PyObject *nv = PyLong_FromLong(v + n);
    int rc = nv ? PyDict_SetItem(counts, kind, nv) : -1;
    Py_XDECREF(nv);
    return rc;
}

/* tally(monitor, records) -> the delivered ones: each record's response time, load and kind counted in the
 * monitor (a canhil.bus.stats.BusMonitor), under the message its tag (or its tag's name) names, else under
 * monitor._message_for(rec), which creates it. */
static PyObject *core_tally(PyObject *module, PyObject *args) {
    PyObject *monitor, *records;
    if (!PyArg_ParseTuple(args, "OO!:tally", &monitor, &PyList_Type, &records))
        return NULL;
    if (PyList_GET_SIZE(records) == 0) /* most calls: the bus ran to an instant where nothing ended */
        return PyList_New(0);
    PyObject *messages = PyObject_GetAttr(monitor, STR_MESSAGES), *load = PyObject_GetAttr(monitor, STR_LOAD);
    PyObject *counter = PyObject_GetAttr(monitor, STR_COUNTER), *counts = NULL, *delivered = NULL;
    if (!messages || !load || !counter || !(counts = PyObject_GetAttr(counter, STR_COUNTS)))
        goto out;
    if (!PyDict_Check(messages) || !PyDict_Check(counts) || !PyObject_TypeCheck(load, &LoadType)) {
        PyErr_SetString(PyExc_TypeError, "tally() needs a BusMonitor");
        goto out;
    }
    delivered = PyList_New(0);
    long n_data = 0, n_remote = 0;
    for (Py_ssize_t j = 0; delivered && j < PyList_GET_SIZE(records); j++) {
        PyObject *item = PyList_GET_ITEM(records, j);
        if (!PyObject_TypeCheck(item, &RecordType)) {
            PyErr_SetString(PyExc_TypeError, "tally() counts FrameRecords");
            Py_CLEAR(delivered);
            break;
        }
        Record *r = (Record *)item;
        PyObject *stats = message_stats(messages, r->tag);
        if (!stats && (PyErr_Occurred() || !(stats = PyObject_CallMethodOneArg(monitor, STR_MESSAGE_FOR, item)))) {
            Py_CLEAR(delivered);
            break;
        }
        int rc = 0;
        if (r->lost) {
            PyObject *lost = PyObject_GetAttr(stats, STR_LOST), *one = PyLong_FromLong(1);
            PyObject *more = lost && one ? PyNumber_Add(lost, one) : NULL;
            rc = more ? PyObject_SetAttr(stats, STR_LOST, more) : -1;
            Py_XDECREF(lost);
            Py_XDECREF(one);
            Py_XDECREF(more);
        } else {
            PyObject *response = PyObject_GetAttr(stats, STR_RESPONSE);
            bt_t t;
            if (!response || !PyObject_TypeCheck(response, &ResponseType)) {
                if (response)
                    PyErr_SetString(PyExc_TypeError, "a message's response must be a ResponseStats");
                rc = -1;
            } else if (bt_sub(r->end, r->queued, &t) < 0)
                rc = -1;
            else {
                rc = response_add((Response *)response, t);
                bt_clear(&t);
            }
            Py_XDECREF(response);
            if (rc == 0)
                rc = load_add((Load *)load, r->start, r->end);
            if (rc == 0)
                rc = PyList_Append(delivered, item);
            if (r->remote)
                n_remote++;
            else
                n_data++;
        }
        Py_DECREF(stats);
        if (rc < 0)
            Py_CLEAR(delivered);
    }
    if (delivered && (count_kind(counts, STR_DATA_KIND, n_data) < 0 || count_kind(counts, STR_REMOTE_KIND, n_remote) < 0))
        Py_CLEAR(delivered);
out:
    Py_XDECREF(messages);
    Py_XDECREF(load);
    Py_XDECREF(counter);
    Py_XDECREF(counts);
    return delivered;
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

/* RK4 steps of dt to time t, the last one shortened to end at t; 1 if the state or the time changed. */
static int advance(SingleTrack *self, double t, double dt, double eps) {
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
    return changed;
}

static PyObject *SingleTrack_advance(SingleTrack *self, PyObject *args) {
    double t, dt, eps;
    if (!PyArg_ParseTuple(args, "ddd:advance", &t, &dt, &eps))
        return NULL;
    return PyBool_FromLong(advance(self, t, dt, eps));
}

typedef struct {
    double alpha_f, alpha_r, fyf, fyr, ay;
} forces_t;

/* The slip angles, axle forces and lateral acceleration of the current state. */
static forces_t forces(const SingleTrack *self) {
    forces_t f;
    double vy = self->vy, r = self->r, delta = self->delta, vx = self->vx;
    f.alpha_f = delta - atan((vy + self->lf * r) / vx);
    f.alpha_r = atan((self->lr * r - vy) / vx);
    f.fyf = tyre_force(&self->front, f.alpha_f);
    f.fyr = tyre_force(&self->rear, f.alpha_r);
    f.ay = (f.fyf * cos(delta) + f.fyr) / self->m;
    return f;
}

static PyObject *SingleTrack_snapshot(SingleTrack *self, PyObject *arg) {
    double delta_cmd = PyFloat_AsDouble(arg);
    if (delta_cmd == -1.0 && PyErr_Occurred())
        return NULL;
    forces_t f = forces(self);
    return Py_BuildValue("(dddddddddddddd)", self->t, self->vx, self->vy, self->r, f.ay, f.fyf, f.fyr, self->delta,
                         delta_cmd, f.alpha_f, f.alpha_r, self->psi, self->x, self->y);
}

/* The yaw-rate tracking error and the peaks of the plant's outputs over the vehicle ECU's 1 ms grid
 * (canhil.ecu.metrics.RunMetrics): added to every emulated millisecond, so they are kept here. */
typedef struct {
    PyObject_HEAD
    long long n;
    double sq_err, peak_err, peak_vy, peak_ay, peak_fyf;
} TrackingStats;

#define RAD2DEG (180.0 / Py_MATH_PI) /* the value of 180.0 / math.pi */

static void tracking_add(TrackingStats *s, double r, double vy, double ay, double fyf, double r_ref) {
    double err = (r - r_ref) * RAD2DEG;
    s->n += 1;
    s->sq_err += err * err;
    if (fabs(err) > s->peak_err)
        s->peak_err = fabs(err);
    if (fabs(vy) > s->peak_vy)
        s->peak_vy = fabs(vy);
    if (fabs(ay) > s->peak_ay)
        s->peak_ay = fabs(ay);
    if (fabs(fyf) > s->peak_fyf)
        s->peak_fyf = fabs(fyf);
}

static PyObject *TrackingStats_add(TrackingStats *self, PyObject *args) {
    double r, vy, ay, fyf, r_ref;
    if (!PyArg_ParseTuple(args, "ddddd:add", &r, &vy, &ay, &fyf, &r_ref))
        return NULL;
    tracking_add(self, r, vy, ay, fyf, r_ref);
    Py_RETURN_NONE;
}

static PyMethodDef TrackingStats_methods[] = {
    {"add", (PyCFunction)TrackingStats_add, METH_VARARGS,
     "add(r, vy, ay, fyf, r_ref): one sample; the error is (r - r_ref) in deg/s."},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef TrackingStats_members[] = {
    {"n", T_LONGLONG, offsetof(TrackingStats, n), READONLY, "samples added"},
    {"sq_err", T_DOUBLE, offsetof(TrackingStats, sq_err), READONLY, "sum of the squared yaw-rate errors, (deg/s)^2"},
    {"peak_err", T_DOUBLE, offsetof(TrackingStats, peak_err), READONLY, "largest |yaw-rate error|, deg/s"},
    {"peak_vy", T_DOUBLE, offsetof(TrackingStats, peak_vy), READONLY, "largest |vy|, m/s"},
    {"peak_ay", T_DOUBLE, offsetof(TrackingStats, peak_ay), READONLY, "largest |ay|, m/s^2"},
    {"peak_fyf", T_DOUBLE, offsetof(TrackingStats, peak_fyf), READONLY, "largest |Fyf|, N"},
    {NULL, 0, 0, 0, NULL},
};

static PyTypeObject TrackingStatsType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "canhil._core.TrackingStats",
    .tp_doc = PyDoc_STR("Yaw-rate tracking error and output peaks over the 1 ms grid (see canhil.ecu.metrics)."),
    .tp_basicsize = sizeof(TrackingStats),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_methods = TrackingStats_methods,
    .tp_members = TrackingStats_members,
};

/* The arguments (t, dt, eps, r_ref, stats) of advance_sample: the numbers into v, the statistics (NULL: an
 * exception is set). */
static TrackingStats *sample_args(PyObject *const *args, Py_ssize_t nargs, double *v) {
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "advance_sample(t, dt, eps, r_ref, stats) takes 5 arguments");
        return NULL;
    }
    if (!PyObject_TypeCheck(args[4], &TrackingStatsType)) {
        PyErr_SetString(PyExc_TypeError, "advance_sample: stats must be a TrackingStats");
        return NULL;
    }
    for (int i = 0; i < 4; i++) {
        v[i] = PyFloat_AsDouble(args[i]);
        if (v[i] == -1.0 && PyErr_Occurred())
            return NULL;
    }
    return (TrackingStats *)args[4];
}

/* advance(t, dt, eps), then the outputs at t added to stats against r_ref: the vehicle ECU's 1 ms step. */
static PyObject *SingleTrack_advance_sample(SingleTrack *self, PyObject *const *args, Py_ssize_t nargs) {
    double v[4];
    TrackingStats *stats = sample_args(args, nargs, v);
    if (!stats)
        return NULL;
    int changed = advance(self, v[0], v[1], v[2]);
    forces_t f = forces(self);
    tracking_add(stats, self->r, self->vy, f.ay, f.fyf, v[3]);
    return PyBool_FromLong(changed);
}

/* The driver's steering request of canhil.vehicle.manoeuvres: rows (kind, a, b, c, d, e) of segments that are
 * summed. Written with the operations of the Python it replaced in the same order, so it gives the same doubles
 * (Py_MATH_PI is math.pi, sin() is what math.sin calls). In C because the vehicle ECU asks for it every 1 ms. */
enum { SEGMENT_SINE = 0, SEGMENT_STEP = 1, SEGMENT_CHIRP = 2 };

typedef struct {
    int kind;
    double p[5];
} segment_t;

/* The rows as segments (PyMem_Free the result); NULL with an exception if they are not rows of 6 numbers. */
static segment_t *read_segments(PyObject *rows, Py_ssize_t *n) {
    PyObject *seq = PySequence_Fast(rows, "steering: the segments must be a sequence of rows");
    if (!seq)
        return NULL;
    *n = PySequence_Fast_GET_SIZE(seq);
    segment_t *out = PyMem_Malloc(sizeof(segment_t) * (*n ? *n : 1));
    if (!out) {
        Py_DECREF(seq);
        PyErr_NoMemory();
        return NULL;
    }
    for (Py_ssize_t i = 0; i < *n; i++) {
        PyObject *row = PySequence_Fast_GET_ITEM(seq, i);
        if (!PyTuple_Check(row) || PyTuple_GET_SIZE(row) != 6) {
            PyErr_SetString(PyExc_TypeError, "steering: each segment is a tuple (kind, a, b, c, d, e)");
            goto fail;
        }
        long kind = PyLong_AsLong(PyTuple_GET_ITEM(row, 0));
        if (kind == -1 && PyErr_Occurred())
            goto fail;
        if (kind != SEGMENT_SINE && kind != SEGMENT_STEP && kind != SEGMENT_CHIRP) {
            PyErr_Format(PyExc_ValueError, "steering: unknown segment kind %ld", kind);
            goto fail;
        }
        out[i].kind = (int)kind;
        for (int k = 0; k < 5; k++) {
            out[i].p[k] = PyFloat_AsDouble(PyTuple_GET_ITEM(row, k + 1));
            if (out[i].p[k] == -1.0 && PyErr_Occurred())
                goto fail;
        }
    }
    Py_DECREF(seq);
    return out;
fail:
    Py_DECREF(seq);
    PyMem_Free(out);
    return NULL;
}

static double steer_at(const segment_t *seg, Py_ssize_t n, double t) {
    double total = 0.0;
    for (Py_ssize_t i = 0; i < n; i++) {
        const double *p = seg[i].p;
        double v = 0.0;
        if (seg[i].kind == SEGMENT_SINE) { /* start, period, amplitude, periods */
            double tau = t - p[0];
            if (!(tau < 0.0 || tau > p[3] * p[1]))
                v = p[2] * sin(2.0 * Py_MATH_PI * tau / p[1]);
        } else if (seg[i].kind == SEGMENT_STEP) { /* start, amplitude */
            v = t >= p[0] ? p[1] : 0.0;
        } else { /* chirp: start, end, amplitude, f0, f1 */
            double tau = t - p[0];
            double span = p[1] - p[0];
            if (!(tau < 0.0 || tau > span))
                v = p[2] * sin(2.0 * Py_MATH_PI * (p[3] * tau + 0.5 * (p[4] - p[3]) * tau * tau / span));
        }
        total += v;
    }
    return total;
}

static PyObject *py_steering(PyObject *self, PyObject *args) {
    PyObject *rows;
    double t;
    if (!PyArg_ParseTuple(args, "Od:steering", &rows, &t))
        return NULL;
    Py_ssize_t n;
    segment_t *seg = read_segments(rows, &n);
    if (!seg)
        return NULL;
    double v = steer_at(seg, n, t);
    PyMem_Free(seg);
    return PyFloat_FromDouble(v);
}

/* The vehicle ECU's 1 ms ticks while a controller steers, each as canhil.ecu.vehicle_ecu's tick does it: the
 * plant stepped to the tick's time and its outputs added to the tracking statistics against the yaw-rate
 * reference vx·δ_sw/den of the driver's request δ_sw. In C because there is one every emulated millisecond. */
static PyObject *SingleTrack_run_ticks(SingleTrack *self, PyObject *args) {
    long long t_ns, last_ns, tick_ns;
    double dt, eps, den;
    PyObject *rows, *stats;
    if (!PyArg_ParseTuple(args, "LLLddOdO!:run_ticks", &t_ns, &last_ns, &tick_ns, &dt, &eps, &rows, &den,
                          &TrackingStatsType, &stats))
        return NULL;
    if (tick_ns <= 0) {
        PyErr_SetString(PyExc_ValueError, "run_ticks: the tick must be positive");
        return NULL;
    }
    Py_ssize_t n;
    segment_t *seg = read_segments(rows, &n);
    if (!seg)
        return NULL;
    for (; t_ns <= last_ns; t_ns += tick_ns) {
        double t = (double)t_ns / 1e9; /* what Python's t_ns / 1_000_000_000 gives below 2**53 */
        if (t < self->t) {
            PyMem_Free(seg);
            PyErr_SetString(PyExc_ValueError, "run_ticks: a tick before the plant's time (it cannot go backwards)");
            return NULL;
        }
        double r_ref = self->vx * steer_at(seg, n, t) / den;
        advance(self, t, dt, eps);
        forces_t f = forces(self);
        tracking_add((TrackingStats *)stats, self->r, self->vy, f.ay, f.fyf, r_ref);
    }
    PyMem_Free(seg);
    return PyLong_FromLongLong(t_ns);
}

static PyMethodDef SingleTrack_methods[] = {
    {"advance", (PyCFunction)SingleTrack_advance, METH_VARARGS,
     "advance(t, dt, eps) -> changed: RK4 steps of dt to time t, the last one shortened to end at t; a last "
     "interval not longer than eps is absorbed into the step before it. True if the state or time changed."},
    {"advance_sample", (PyCFunction)(void (*)(void))SingleTrack_advance_sample, METH_FASTCALL,
     "advance_sample(t, dt, eps, r_ref, stats) -> changed: advance(t, dt, eps), then the outputs at t added to the "
     "TrackingStats stats against the yaw-rate reference r_ref."},
    {"run_ticks", (PyCFunction)SingleTrack_run_ticks, METH_VARARGS,
     "run_ticks(t_ns, last_ns, tick_ns, dt, eps, steering, den, stats) -> the next tick's time: at t_ns, "
     "t_ns + tick_ns, ... up to last_ns, advance(t, dt, eps) and add the outputs at t to stats against the "
     "reference vx * steering(t) / den (see steering())."},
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

/* ---------------------------------------------------------------------------------------------------------
 * The CommonRoad multi-body model (MB) of commonroad-vehicle-models (import vehiclemodels; Althoff and
 * Würsching, "CommonRoad: Vehicle Models", 2020): vehicle_dynamics_mb and its PAC2002 tyre, written out with
 * the operations of the library's Python in the same order (a call repeated with the same argument is made
 * once: the same bits), so that its derivatives are the library's to the bit; the RK4 step around it. In C
 * because one evaluation in Python costs about 20 µs and the vehicle ECU takes four per emulated millisecond.
 * Differences from the library: the front and rear axles may have tyre sets of their own (the paper's car in
 * MB form needs two cornering stiffnesses), and the low-speed kinematic branch (|vx| < 0.1 m/s) is not here:
 * the plant stops at MB_MIN_VX first.
 */

#define MB_N 29     /* the library's states */
#define MB_NX 30    /* and the speed controller's integral */
#define MB_G 9.81   /* the library's g */

#define PAC_FIELDS(X)                                                                                          \
    X(p_cx1) X(p_dx1) X(p_dx3) X(p_ex1) X(p_kx1) X(p_hx1) X(p_vx1) X(r_bx1) X(r_bx2) X(r_cx1) X(r_ex1) X(r_hx1) \
    X(p_cy1) X(p_dy1) X(p_dy3) X(p_ey1) X(p_ky1) X(p_hy1) X(p_hy3) X(p_vy1) X(p_vy3) X(r_by1) X(r_by2)        \
    X(r_by3) X(r_cy1) X(r_ey1) X(r_hy1) X(r_vy1) X(r_vy3) X(r_vy4) X(r_vy5) X(r_vy6)
#define BODY_FIELDS(X)                                                                                         \
    X(m) X(m_s) X(m_uf) X(m_ur) X(a) X(b) X(I_Phi_s) X(I_y_s) X(I_z) X(I_xz_s) X(K_sf) X(K_sdf) X(K_sr) X(K_sdr) \
    X(T_f) X(T_r) X(K_ras) X(K_tsf) X(K_tsr) X(K_rad) X(K_zt) X(h_raf) X(h_rar) X(h_s) X(I_uf) X(I_ur) X(I_y_w) \
    X(K_lt) X(R_w) X(T_sb) X(T_se) X(D_f) X(D_r) X(E_f) X(E_r)
#define STEERING_FIELDS(X) X(min) X(max) X(v_min) X(v_max)
#define LONGITUDINAL_FIELDS(X) X(a_max) X(v_switch) X(v_min) X(v_max)

#define MB_DECLARE(name) double name;
typedef struct { PAC_FIELDS(MB_DECLARE) } pac_t;
typedef struct { STEERING_FIELDS(MB_DECLARE) } mb_steering_t;
typedef struct { LONGITUDINAL_FIELDS(MB_DECLARE) } mb_longitudinal_t;
typedef struct {
    BODY_FIELDS(MB_DECLARE)
    mb_steering_t steering;
    mb_longitudinal_t longitudinal;
    pac_t front, rear;
} mb_params;

typedef struct {
    const char *name;
    size_t offset;
} mb_field_t;

#define MB_BODY_ENTRY(f) {"body." #f, offsetof(mb_params, f)},
#define MB_STEERING_ENTRY(f) {"steering." #f, offsetof(mb_params, steering) + offsetof(mb_steering_t, f)},
#define MB_LONGITUDINAL_ENTRY(f) {"longitudinal." #f, offsetof(mb_params, longitudinal) + offsetof(mb_longitudinal_t, f)},
#define MB_FRONT_ENTRY(f) {"front." #f, offsetof(mb_params, front) + offsetof(pac_t, f)},
#define MB_REAR_ENTRY(f) {"rear." #f, offsetof(mb_params, rear) + offsetof(pac_t, f)},
static const mb_field_t MB_FIELDS[] = {
    BODY_FIELDS(MB_BODY_ENTRY) STEERING_FIELDS(MB_STEERING_ENTRY) LONGITUDINAL_FIELDS(MB_LONGITUDINAL_ENTRY)
    PAC_FIELDS(MB_FRONT_ENTRY) PAC_FIELDS(MB_REAR_ENTRY)
};
#define MB_N_FIELDS ((Py_ssize_t)(sizeof(MB_FIELDS) / sizeof(MB_FIELDS[0])))

/* The parameters from a sequence of MB_N_FIELDS numbers in MB_FIELDS order (MB_PARAMETERS in Python). */
static int read_mb_params(PyObject *row, mb_params *p) {
    PyObject *seq = PySequence_Fast(row, "MB parameters must be a sequence of numbers");
    if (!seq)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) != MB_N_FIELDS) {
        PyErr_Format(PyExc_ValueError, "MB parameters: %zd numbers expected, got %zd", MB_N_FIELDS,
                     PySequence_Fast_GET_SIZE(seq));
        Py_DECREF(seq);
        return -1;
    }
    for (Py_ssize_t i = 0; i < MB_N_FIELDS; i++) {
        double v = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        if (v == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return -1;
        }
        *(double *)((char *)p + MB_FIELDS[i].offset) = v;
    }
    Py_DECREF(seq);
    return 0;
}

/* x ** 2 in Python is libm's pow(x, 2.0), which is not always x * x correctly rounded; GCC would fold a call
 * with the constant 2.0 into that product, so the exponent is read where the compiler cannot see it. */
static double py_square(double x) {
    static volatile double two = 2.0;
    return pow(x, two);
}

/* vehiclemodels.utils.tire_model */
static double pac_sign(double x) { return x > 0 ? 1.0 : (x < 0 ? -1.0 : 0.0); }

static double pac_longitudinal(double kappa, double gamma, double F_z, const pac_t *p) {
    kappa = -kappa;
    double S_hx = p->p_hx1;
    double S_vx = F_z * p->p_vx1;
    double kappa_x = kappa + S_hx;
    double mu_x = p->p_dx1 * (1.0 - p->p_dx3 * py_square(gamma));
    double C_x = p->p_cx1;
    double D_x = mu_x * F_z;
    double E_x = p->p_ex1;
    double K_x = F_z * p->p_kx1;
    double B_x = K_x / (C_x * D_x);
    double Bk = B_x * kappa_x;
    return D_x * sin(C_x * atan(Bk - E_x * (Bk - atan(Bk))) + S_vx);
}

static double pac_lateral(double alpha, double gamma, double F_z, const pac_t *p, double *mu_y_out) {
    double s = pac_sign(gamma);
    double S_hy = s * (p->p_hy1 + p->p_hy3 * fabs(gamma));
    double S_vy = s * F_z * (p->p_vy1 + p->p_vy3 * fabs(gamma));
    double alpha_y = alpha + S_hy;
    double mu_y = p->p_dy1 * (1.0 - p->p_dy3 * py_square(gamma));
    double C_y = p->p_cy1;
    double D_y = mu_y * F_z;
    double E_y = p->p_ey1;
    double K_y = F_z * p->p_ky1;
    double B_y = K_y / (C_y * D_y);
    double Ba = B_y * alpha_y;
    *mu_y_out = mu_y;
    return D_y * sin(C_y * atan(Ba - E_y * (Ba - atan(Ba)))) + S_vy;
}

static double pac_longitudinal_comb(double kappa, double alpha, double F0_x, const pac_t *p) {
    double S_hxalpha = p->r_hx1;
    double alpha_s = alpha + S_hxalpha;
    double B_xalpha = p->r_bx1 * cos(atan(p->r_bx2 * kappa));
    double C_xalpha = p->r_cx1;
    double E_xalpha = p->r_ex1;
    double Bs = B_xalpha * S_hxalpha;
    double D_xalpha = F0_x / (cos(C_xalpha * atan(Bs - E_xalpha * (Bs - atan(Bs)))));
    double Ba = B_xalpha * alpha_s;
    return D_xalpha * cos(C_xalpha * atan(Ba - E_xalpha * (Ba - atan(Ba))));
}

static double pac_lateral_comb(double kappa, double alpha, double gamma, double mu_y, double F_z, double F0_y,
                               const pac_t *p) {
    double S_hykappa = p->r_hy1;
    double kappa_s = kappa + S_hykappa;
    double B_ykappa = p->r_by1 * cos(atan(p->r_by2 * (alpha - p->r_by3)));
    double C_ykappa = p->r_cy1;
    double E_ykappa = p->r_ey1;
    double Bs = B_ykappa * S_hykappa;
    double D_ykappa = F0_y / (cos(C_ykappa * atan(Bs - E_ykappa * (Bs - atan(Bs)))));
    double D_vykappa = mu_y * F_z * (p->r_vy1 + p->r_vy3 * gamma) * cos(atan(p->r_vy4 * alpha));
    double S_vykappa = D_vykappa * sin(p->r_vy5 * atan(p->r_vy6 * kappa));
    double Bk = B_ykappa * kappa_s;
    return D_ykappa * cos(C_ykappa * atan(Bk - E_ykappa * (Bk - atan(Bk)))) + S_vykappa;
}

/* vehiclemodels.utils.steering_constraints and acceleration_constraints */
static double mb_steering_constraints(double angle, double rate, const mb_steering_t *p) {
    if ((angle <= p->min && rate <= 0) || (angle >= p->max && rate >= 0))
        return 0.0;
    if (rate <= p->v_min)
        return p->v_min;
    if (rate >= p->v_max)
        return p->v_max;
    return rate;
}

static double mb_acceleration_constraints(double velocity, double acceleration, const mb_longitudinal_t *p) {
    double pos_limit = velocity > p->v_switch ? p->a_max * p->v_switch / velocity : p->a_max;
    if ((velocity <= p->v_min && acceleration <= 0) || (velocity >= p->v_max && acceleration >= 0))
        return 0.0;
    if (acceleration <= -p->a_max)
        return -p->a_max;
    if (acceleration >= pos_limit)
        return pos_limit;
    return acceleration;
}

/* What the outputs need of an evaluation, per wheel in the order LF, RF, LR, RR. */
typedef struct {
    double F_z[4], F_x[4], F_y[4], alpha[4];
} mb_wheels;

#define MB_KINEMATIC_VX 0.1 /* below this |vx| the library switches to its kinematic model (not built here) */

/* vehicle_dynamics_mb(x, u, p) into f (MB_N values) for |x[3]| >= MB_KINEMATIC_VX; w (if not NULL) gets the
 * wheels' forces. The variable names are the library's. */
static void mb_rhs(const mb_params *p, const double *x, double u_steer, double u_accel, double *f, mb_wheels *w) {
    const double g = MB_G;
    double u0 = mb_steering_constraints(x[2], u_steer, &p->steering);
    double u1 = mb_acceleration_constraints(x[3], u_accel, &p->longitudinal);

    double beta = atan(x[10] / x[3]);
    double vel = sqrt(py_square(x[3]) + py_square(x[10]));

    double cos13 = cos(x[13]), sin13 = sin(x[13]), cos18 = cos(x[18]), sin18 = sin(x[18]);
    double hTf = 0.5 * p->T_f, hTr = 0.5 * p->T_r;
    double F_z_LF = (x[16] + p->R_w * (cos13 - 1) - hTf * sin13) * p->K_zt;
    double F_z_RF = (x[16] + p->R_w * (cos13 - 1) + hTf * sin13) * p->K_zt;
    double F_z_LR = (x[21] + p->R_w * (cos18 - 1) - hTr * sin18) * p->K_zt;
    double F_z_RR = (x[21] + p->R_w * (cos18 - 1) + hTr * sin18) * p->K_zt;

    double cos2 = cos(x[2]), sin2 = sin(x[2]);
    double u_w_lf = (x[3] + hTf * x[5]) * cos2 + (x[10] + p->a * x[5]) * sin2;
    double u_w_rf = (x[3] - hTf * x[5]) * cos2 + (x[10] + p->a * x[5]) * sin2;
    double u_w_lr = x[3] + hTr * x[5];
    double u_w_rr = x[3] - hTr * x[5];
    if (u_w_lf < 0.0)
        u_w_lf *= 0;
    if (u_w_rf < 0.0)
        u_w_rf *= 0;
    if (u_w_lr < 0.0)
        u_w_lr *= 0;
    if (u_w_rr < 0.0)
        u_w_rr *= 0;
    double s_lf = 1 - p->R_w * x[23] / u_w_lf;
    double s_rf = 1 - p->R_w * x[24] / u_w_rf;
    double s_lr = 1 - p->R_w * x[25] / u_w_lr;
    double s_rr = 1 - p->R_w * x[26] / u_w_rr;

    double alpha_LF = atan((x[10] + p->a * x[5] - x[14] * (p->R_w - x[16])) / (x[3] + hTf * x[5])) - x[2];
    double alpha_RF = atan((x[10] + p->a * x[5] - x[14] * (p->R_w - x[16])) / (x[3] - hTf * x[5])) - x[2];
    double alpha_LR = atan((x[10] - p->b * x[5] - x[19] * (p->R_w - x[21])) / (x[3] + hTr * x[5]));
    double alpha_RR = atan((x[10] - p->b * x[5] - x[19] * (p->R_w - x[21])) / (x[3] - hTr * x[5]));

    double cos6 = cos(x[6]), sin6 = sin(x[6]);
    double z_SLF = (p->h_s - p->R_w + x[16] - x[11]) / cos6 - p->h_s + p->R_w + p->a * x[8] + 0.5 * (x[6] - x[13]) * p->T_f;
    double z_SRF = (p->h_s - p->R_w + x[16] - x[11]) / cos6 - p->h_s + p->R_w + p->a * x[8] - 0.5 * (x[6] - x[13]) * p->T_f;
    double z_SLR = (p->h_s - p->R_w + x[21] - x[11]) / cos6 - p->h_s + p->R_w - p->b * x[8] + 0.5 * (x[6] - x[18]) * p->T_r;
    double z_SRR = (p->h_s - p->R_w + x[21] - x[11]) / cos6 - p->h_s + p->R_w - p->b * x[8] - 0.5 * (x[6] - x[18]) * p->T_r;

    double dz_SLF = x[17] - x[12] + p->a * x[9] + 0.5 * (x[7] - x[14]) * p->T_f;
    double dz_SRF = x[17] - x[12] + p->a * x[9] - 0.5 * (x[7] - x[14]) * p->T_f;
    double dz_SLR = x[22] - x[12] - p->b * x[9] + 0.5 * (x[7] - x[19]) * p->T_r;
    double dz_SRR = x[22] - x[12] - p->b * x[9] - 0.5 * (x[7] - x[19]) * p->T_r;

    double gamma_LF = x[6] + p->D_f * z_SLF + p->E_f * py_square(z_SLF);
    double gamma_RF = x[6] - p->D_f * z_SRF - p->E_f * py_square(z_SRF);
    double gamma_LR = x[6] + p->D_r * z_SLR + p->E_r * py_square(z_SLR);
    double gamma_RR = x[6] - p->D_r * z_SRR - p->E_r * py_square(z_SRR);

    const pac_t *tf = &p->front, *tr = &p->rear;
    double F0_x_LF = pac_longitudinal(s_lf, gamma_LF, F_z_LF, tf);
    double F0_x_RF = pac_longitudinal(s_rf, gamma_RF, F_z_RF, tf);
    double F0_x_LR = pac_longitudinal(s_lr, gamma_LR, F_z_LR, tr);
    double F0_x_RR = pac_longitudinal(s_rr, gamma_RR, F_z_RR, tr);

    double mu_y_LF, mu_y_RF, mu_y_LR, mu_y_RR;
    double F0_y_LF = pac_lateral(alpha_LF, gamma_LF, F_z_LF, tf, &mu_y_LF);
    double F0_y_RF = pac_lateral(alpha_RF, gamma_RF, F_z_RF, tf, &mu_y_RF);
    double F0_y_LR = pac_lateral(alpha_LR, gamma_LR, F_z_LR, tr, &mu_y_LR);
    double F0_y_RR = pac_lateral(alpha_RR, gamma_RR, F_z_RR, tr, &mu_y_RR);

    double F_x_LF = pac_longitudinal_comb(s_lf, alpha_LF, F0_x_LF, tf);
    double F_x_RF = pac_longitudinal_comb(s_rf, alpha_RF, F0_x_RF, tf);
    double F_x_LR = pac_longitudinal_comb(s_lr, alpha_LR, F0_x_LR, tr);
    double F_x_RR = pac_longitudinal_comb(s_rr, alpha_RR, F0_x_RR, tr);

    double F_y_LF = pac_lateral_comb(s_lf, alpha_LF, gamma_LF, mu_y_LF, F_z_LF, F0_y_LF, tf);
    double F_y_RF = pac_lateral_comb(s_rf, alpha_RF, gamma_RF, mu_y_RF, F_z_RF, F0_y_RF, tf);
    double F_y_LR = pac_lateral_comb(s_lr, alpha_LR, gamma_LR, mu_y_LR, F_z_LR, F0_y_LR, tr);
    double F_y_RR = pac_lateral_comb(s_rr, alpha_RR, gamma_RR, mu_y_RR, F_z_RR, F0_y_RR, tr);

    double delta_z_f = p->h_s - p->R_w + x[16] - x[11];
    double delta_z_r = p->h_s - p->R_w + x[21] - x[11];
    double delta_phi_f = x[6] - x[13];
    double delta_phi_r = x[6] - x[18];
    double dot_delta_phi_f = x[7] - x[14];
    double dot_delta_phi_r = x[7] - x[19];
    double dot_delta_z_f = x[17] - x[12];
    double dot_delta_z_r = x[22] - x[12];
    double dot_delta_y_f = x[10] + p->a * x[5] - x[15];
    double dot_delta_y_r = x[10] - p->b * x[5] - x[20];

    double delta_f = delta_z_f * sin6 - x[27] * cos6 - (p->h_raf - p->R_w) * sin(delta_phi_f);
    double delta_r = delta_z_r * sin6 - x[28] * cos6 - (p->h_rar - p->R_w) * sin(delta_phi_r);
    double dot_delta_f = (delta_z_f * cos6 + x[27] * sin6) * x[7] + dot_delta_z_f * sin6 - dot_delta_y_f * cos6 -
                         (p->h_raf - p->R_w) * cos(delta_phi_f) * dot_delta_phi_f;
    double dot_delta_r = (delta_z_r * cos6 + x[28] * sin6) * x[7] + dot_delta_z_r * sin6 - dot_delta_y_r * cos6 -
                         (p->h_rar - p->R_w) * cos(delta_phi_r) * dot_delta_phi_r;

    double F_RAF = delta_f * p->K_ras + dot_delta_f * p->K_rad;
    double F_RAR = delta_r * p->K_ras + dot_delta_r * p->K_rad;

    double F_SLF = p->m_s * g * p->b / (2 * (p->a + p->b)) - z_SLF * p->K_sf - dz_SLF * p->K_sdf + (x[6] - x[13]) * p->K_tsf / p->T_f;
    double F_SRF = p->m_s * g * p->b / (2 * (p->a + p->b)) - z_SRF * p->K_sf - dz_SRF * p->K_sdf - (x[6] - x[13]) * p->K_tsf / p->T_f;
    double F_SLR = p->m_s * g * p->a / (2 * (p->a + p->b)) - z_SLR * p->K_sr - dz_SLR * p->K_sdr + (x[6] - x[18]) * p->K_tsr / p->T_r;
    double F_SRR = p->m_s * g * p->a / (2 * (p->a + p->b)) - z_SRR * p->K_sr - dz_SRR * p->K_sdr - (x[6] - x[18]) * p->K_tsr / p->T_r;

    double sumX = F_x_LR + F_x_RR + (F_x_LF + F_x_RF) * cos2 - (F_y_LF + F_y_RF) * sin2;
    double sumN = (F_y_LF + F_y_RF) * p->a * cos2 + (F_x_LF + F_x_RF) * p->a * sin2 +
                  (F_y_RF - F_y_LF) * 0.5 * p->T_f * sin2 + (F_x_LF - F_x_RF) * 0.5 * p->T_f * cos2 +
                  (F_x_LR - F_x_RR) * 0.5 * p->T_r - (F_y_LR + F_y_RR) * p->b;
    double sumY_s = (F_RAF + F_RAR) * cos6 + (F_SLF + F_SLR + F_SRF + F_SRR) * sin6;
    double sumL = 0.5 * F_SLF * p->T_f + 0.5 * F_SLR * p->T_r - 0.5 * F_SRF * p->T_f - 0.5 * F_SRR * p->T_r -
                  F_RAF / cos6 * (p->h_s - x[11] - p->R_w + x[16] - (p->h_raf - p->R_w) * cos13) -
                  F_RAR / cos6 * (p->h_s - x[11] - p->R_w + x[21] - (p->h_rar - p->R_w) * cos18);
    double sumZ_s = (F_SLF + F_SLR + F_SRF + F_SRR) * cos6 - (F_RAF + F_RAR) * sin6;
    double sumM_s = p->a * (F_SLF + F_SRF) - p->b * (F_SLR + F_SRR) +
                    ((F_x_LF + F_x_RF) * cos2 - (F_y_LF + F_y_RF) * sin2 + F_x_LR + F_x_RR) * (p->h_s - x[11]);

    double sumL_uf = 0.5 * F_SRF * p->T_f - 0.5 * F_SLF * p->T_f - F_RAF * (p->h_raf - p->R_w) +
                     F_z_LF * (p->R_w * sin13 + 0.5 * p->T_f * cos13 - p->K_lt * F_y_LF) -
                     F_z_RF * (-p->R_w * sin13 + 0.5 * p->T_f * cos13 + p->K_lt * F_y_RF) -
                     ((F_y_LF + F_y_RF) * cos2 + (F_x_LF + F_x_RF) * sin2) * (p->R_w - x[16]);
    double sumL_ur = 0.5 * F_SRR * p->T_r - 0.5 * F_SLR * p->T_r - F_RAR * (p->h_rar - p->R_w) +
                     F_z_LR * (p->R_w * sin18 + 0.5 * p->T_r * cos18 - p->K_lt * F_y_LR) -
                     F_z_RR * (-p->R_w * sin18 + 0.5 * p->T_r * cos18 + p->K_lt * F_y_RR) -
                     (F_y_LR + F_y_RR) * (p->R_w - x[21]);
    double sumZ_uf = F_z_LF + F_z_RF + F_RAF * sin6 - (F_SLF + F_SRF) * cos6;
    double sumZ_ur = F_z_LR + F_z_RR + F_RAR * sin6 - (F_SLR + F_SRR) * cos6;
    double sumY_uf = (F_y_LF + F_y_RF) * cos2 + (F_x_LF + F_x_RF) * sin2 - F_RAF * cos6 - (F_SLF + F_SRF) * sin6;
    double sumY_ur = (F_y_LR + F_y_RR) - F_RAR * cos6 - (F_SLR + F_SRR) * sin6;

    f[0] = cos(beta + x[4]) * vel;
    f[1] = sin(beta + x[4]) * vel;
    f[2] = u0;
    f[3] = 1 / p->m * sumX + x[5] * x[10];
    f[4] = x[5];
    f[5] = 1 / (p->I_z - py_square(p->I_xz_s) / p->I_Phi_s) * (sumN + p->I_xz_s / p->I_Phi_s * sumL);
    f[6] = x[7];
    f[7] = 1 / (p->I_Phi_s - py_square(p->I_xz_s) / p->I_z) * (p->I_xz_s / p->I_z * sumN + sumL);
    f[8] = x[9];
    f[9] = 1 / p->I_y_s * sumM_s;
    f[10] = 1 / p->m_s * sumY_s - x[5] * x[3];
    f[11] = x[12];
    f[12] = g - 1 / p->m_s * sumZ_s;
    f[13] = x[14];
    f[14] = 1 / p->I_uf * sumL_uf;
    f[15] = 1 / p->m_uf * sumY_uf - x[5] * x[3];
    f[16] = x[17];
    f[17] = g - 1 / p->m_uf * sumZ_uf;
    f[18] = x[19];
    f[19] = 1 / p->I_ur * sumL_ur;
    f[20] = 1 / p->m_ur * sumY_ur - x[5] * x[3];
    f[21] = x[22];
    f[22] = g - 1 / p->m_ur * sumZ_ur;

    double T_B, T_E;
    if (u1 > 0) {
        T_B = 0.0;
        T_E = p->m * p->R_w * u1;
    } else {
        T_B = p->m * p->R_w * u1;
        T_E = 0.;
    }
    f[23] = 1 / p->I_y_w * (-p->R_w * F_x_LF + 0.5 * p->T_sb * T_B + 0.5 * p->T_se * T_E);
    f[24] = 1 / p->I_y_w * (-p->R_w * F_x_RF + 0.5 * p->T_sb * T_B + 0.5 * p->T_se * T_E);
    f[25] = 1 / p->I_y_w * (-p->R_w * F_x_LR + 0.5 * (1 - p->T_sb) * T_B + 0.5 * (1 - p->T_se) * T_E);
    f[26] = 1 / p->I_y_w * (-p->R_w * F_x_RR + 0.5 * (1 - p->T_sb) * T_B + 0.5 * (1 - p->T_se) * T_E);
    for (int i = 23; i < 27; i++)
        if (x[i] < 0.0)
            f[i] = 0.0;
    f[27] = dot_delta_y_f;
    f[28] = dot_delta_y_r;

    if (w) {
        double fz[4] = {F_z_LF, F_z_RF, F_z_LR, F_z_RR}, fx[4] = {F_x_LF, F_x_RF, F_x_LR, F_x_RR};
        double fy[4] = {F_y_LF, F_y_RF, F_y_LR, F_y_RR}, al[4] = {alpha_LF, alpha_RF, alpha_LR, alpha_RR};
        memcpy(w->F_z, fz, sizeof fz);
        memcpy(w->F_x, fx, sizeof fx);
        memcpy(w->F_y, fy, sizeof fy);
        memcpy(w->alpha, al, sizeof al);
    }
}

static PyObject *py_mb_derivatives(PyObject *self, PyObject *args) {
    PyObject *row, *state;
    double u_steer, u_accel;
    if (!PyArg_ParseTuple(args, "OOdd:mb_derivatives", &row, &state, &u_steer, &u_accel))
        return NULL;
    mb_params p;
    if (read_mb_params(row, &p))
        return NULL;
    double x[MB_N], f[MB_N];
    PyObject *seq = PySequence_Fast(state, "mb_derivatives: the state must be a sequence of 29 numbers");
    if (!seq)
        return NULL;
    if (PySequence_Fast_GET_SIZE(seq) != MB_N) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "mb_derivatives: the state has %d numbers", MB_N);
        return NULL;
    }
    for (int i = 0; i < MB_N; i++) {
        x[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        if (x[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return NULL;
        }
    }
    Py_DECREF(seq);
    if (!(fabs(x[3]) >= MB_KINEMATIC_VX)) {
        PyErr_SetString(PyExc_ValueError, "mb_derivatives: |vx| below 0.1 m/s (the library's kinematic branch)");
        return NULL;
    }
    mb_rhs(&p, x, u_steer, u_accel, f, NULL);
    PyObject *out = PyTuple_New(MB_N);
    if (!out)
        return NULL;
    for (int i = 0; i < MB_N; i++)
        PyTuple_SET_ITEM(out, i, PyFloat_FromDouble(f[i]));
    return out;
}

/* The plant: MB's states, the road-wheel angle from canhil's actuator (solved exactly, as the single-track
 * plant's: the state x[2] is set from it and its derivative is the steering-rate input u1), and a speed
 * controller that holds the scenario's speed profile v0 + accel·t with the acceleration input u2:
 * u2 = accel + kp·(v_ref − vx) + ki·∫(v_ref − vx), in continuous time (its integral is state 29). */
enum { MB_OK = 0, MB_NOT_FINITE = 1, MB_TOO_SLOW = 2, MB_LIFT_OFF = 3, MB_WHEEL_BACKWARDS = 4 };

typedef struct {
    PyObject_HEAD
    mb_params p;
    double steer_lag, steer_rate, v0, accel, kp, ki, min_vx;
    double x[MB_NX];
    double target, t;
    int event, event_wheel; /* MB_* and the wheel (0..3: LF, RF, LR, RR) it concerns, if any */
    double event_t;
    /* the evaluation at the current (t, x): RK4's first stage, and what the outputs are read from */
    int have_k1;
    double k1[MB_NX];
    mb_wheels w1;
} MultiBody;

/* dδ/dt of the actuator at δ (the exact solution's derivative). */
static double actuator_rate(double delta, double target, double lag, double rate) {
    double error = target - delta;
    if (lag == 0.0)
        return error > 0 ? rate : (error < 0 ? -rate : 0.0);
    double v = error / lag;
    return v > rate ? rate : (v < -rate ? -rate : v);
}

/* The 30 derivatives at time t and state x (whose x[2] is the actuator's exact angle). */
static void mb_stage(const MultiBody *s, double t, const double *x, double *k, mb_wheels *w) {
    double v_error = s->v0 + s->accel * t - x[3];
    double u_accel = s->accel + s->kp * v_error + s->ki * x[29];
    mb_rhs(&s->p, x, actuator_rate(x[2], s->target, s->steer_lag, s->steer_rate), u_accel, k, w);
    k[29] = v_error;
}

static void mb_first_stage(MultiBody *s) {
    if (!s->have_k1) {
        mb_stage(s, s->t, s->x, s->k1, &s->w1);
        s->have_k1 = 1;
    }
}

/* The tyre load of wheel i at state x (the library's F_z formula). */
static double mb_wheel_load(const mb_params *p, const double *x, int i) {
    int front = i < 2, left = i % 2 == 0;
    double roll = front ? x[13] : x[18], z = front ? x[16] : x[21], half = 0.5 * (front ? p->T_f : p->T_r);
    double lateral = half * sin(roll);
    return (z + p->R_w * (cos(roll) - 1) + (left ? -lateral : lateral)) * p->K_zt;
}

/* Why x is outside the model's valid range (MB_OK: it is not); *wheel gets the wheel concerned. */
static int mb_check(const MultiBody *s, const double *x, int *wheel) {
    for (int i = 0; i < MB_NX; i++)
        if (!isfinite(x[i]))
            return MB_NOT_FINITE;
    if (x[3] < s->min_vx)
        return MB_TOO_SLOW;
    for (int i = 0; i < 4; i++) {
        *wheel = i;
        if (x[23 + i] < 0.0)
            return MB_WHEEL_BACKWARDS;
        if (!(mb_wheel_load(&s->p, x, i) > 0.0))
            return MB_LIFT_OFF;
    }
    *wheel = -1;
    return MB_OK;
}

/* One RK4 step of h seconds (the same combination as the single-track plant's); a state outside the valid
 * range is not taken: the plant stays where it was and records the event (it integrates no further). */
static void mb_rk4_step(MultiBody *s, double h) {
    double *x = s->x;
    double d0 = x[2];
    double dh = actuator_step(d0, s->target, 0.5 * h, s->steer_lag, s->steer_rate);
    double d1 = actuator_step(d0, s->target, h, s->steer_lag, s->steer_rate);
    double g = 0.5 * h, w = h / 6.0;
    double x2[MB_NX], x3[MB_NX], x4[MB_NX], k2[MB_NX], k3[MB_NX], k4[MB_NX], out[MB_NX];
    mb_first_stage(s);
    const double *k1 = s->k1;
    for (int i = 0; i < MB_NX; i++)
        x2[i] = x[i] + g * k1[i];
    x2[2] = dh;
    mb_stage(s, s->t + g, x2, k2, NULL);
    for (int i = 0; i < MB_NX; i++)
        x3[i] = x[i] + g * k2[i];
    x3[2] = dh;
    mb_stage(s, s->t + g, x3, k3, NULL);
    for (int i = 0; i < MB_NX; i++)
        x4[i] = x[i] + h * k3[i];
    x4[2] = d1;
    mb_stage(s, s->t + h, x4, k4, NULL);
    for (int i = 0; i < MB_NX; i++)
        out[i] = x[i] + w * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
    out[2] = d1;
    int wheel = -1;
    int why = mb_check(s, out, &wheel);
    if (why != MB_OK) {
        s->event = why;
        s->event_wheel = wheel;
        s->event_t = s->t + h;
        return;
    }
    memcpy(x, out, sizeof out);
    s->have_k1 = 0;
}

/* RK4 steps of dt to time t, the last one shortened to end at t (as the single-track plant's advance); after
 * an event the time moves on and the state stays. 1 if the state or the time changed. */
static int mb_advance(MultiBody *self, double t, double dt, double eps) {
    int changed = 0;
    while (!self->event && t - self->t > dt + eps) {
        mb_rk4_step(self, dt);
        if (self->event)
            break;
        self->t += dt;
        changed = 1;
    }
    double h = t - self->t;
    if (!self->event && h > eps) {
        mb_rk4_step(self, h);
        changed = 1;
    }
    if (t != self->t) {
        self->t = t;
        self->have_k1 = 0; /* the speed controller's reference moved */
        changed = 1;
    }
    return changed;
}

static int MultiBody_init(MultiBody *self, PyObject *args, PyObject *kwargs) {
    static char *names[] = {"params", "steer_lag", "steer_rate", "v0", "accel", "kp", "ki", "min_vx", NULL};
    PyObject *row;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "Oddddddd:MultiBody", names, &row, &self->steer_lag,
                                     &self->steer_rate, &self->v0, &self->accel, &self->kp, &self->ki, &self->min_vx))
        return -1;
    if (read_mb_params(row, &self->p))
        return -1;
    memset(self->x, 0, sizeof self->x);
    self->target = self->t = self->event_t = 0.0;
    self->event = MB_OK;
    self->event_wheel = -1;
    self->have_k1 = 0;
    return 0;
}

static PyObject *MultiBody_get_state(MultiBody *self, void *c) {
    PyObject *out = PyTuple_New(MB_NX);
    if (!out)
        return NULL;
    for (int i = 0; i < MB_NX; i++)
        PyTuple_SET_ITEM(out, i, PyFloat_FromDouble(self->x[i]));
    return out;
}

static int MultiBody_set_state(MultiBody *self, PyObject *value, void *c) {
    if (!value) {
        PyErr_SetString(PyExc_AttributeError, "cannot delete the state");
        return -1;
    }
    PyObject *seq = PySequence_Fast(value, "the MB state is a sequence of 30 numbers");
    if (!seq)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) != MB_NX) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "the MB state is %d numbers (29 of the model, the speed controller's "
                     "integral)", MB_NX);
        return -1;
    }
    double x[MB_NX];
    for (int i = 0; i < MB_NX; i++) {
        x[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        if (x[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return -1;
        }
    }
    Py_DECREF(seq);
    memcpy(self->x, x, sizeof x);
    self->have_k1 = 0;
    return 0;
}

static PyObject *MultiBody_advance(MultiBody *self, PyObject *args) {
    double t, dt, eps;
    if (!PyArg_ParseTuple(args, "ddd:advance", &t, &dt, &eps))
        return NULL;
    return PyBool_FromLong(mb_advance(self, t, dt, eps));
}

typedef struct {
    double ay, fyf, fyr, alpha_f, alpha_r;
} mb_outputs;

static mb_outputs mb_read(MultiBody *s) {
    mb_first_stage(s);
    const mb_wheels *w = &s->w1;
    mb_outputs o;
    o.ay = s->k1[10] + s->x[5] * s->x[3];
    o.fyf = w->F_y[0] + w->F_y[1];
    o.fyr = w->F_y[2] + w->F_y[3];
    o.alpha_f = -0.5 * (w->alpha[0] + w->alpha[1]); /* canhil's sign: the library's slip angle is the negative */
    o.alpha_r = -0.5 * (w->alpha[2] + w->alpha[3]);
    return o;
}

static PyObject *MultiBody_snapshot(MultiBody *self, PyObject *arg) {
    double delta_cmd = PyFloat_AsDouble(arg);
    if (delta_cmd == -1.0 && PyErr_Occurred())
        return NULL;
    mb_outputs o = mb_read(self);
    const double *x = self->x;
    return Py_BuildValue("(dddddddddddddd)", self->t, x[3], x[10], x[5], o.ay, o.fyf, o.fyr, x[2], delta_cmd,
                         o.alpha_f, o.alpha_r, x[4], x[0], x[1]);
}

static PyObject *MultiBody_body(MultiBody *self, PyObject *unused) {
    mb_read(self);
    const double *x = self->x, *fz = self->w1.F_z;
    return Py_BuildValue("(dddddd)", x[6], x[8], fz[0], fz[1], fz[2], fz[3]);
}

static PyObject *MultiBody_advance_sample(MultiBody *self, PyObject *const *args, Py_ssize_t nargs) {
    double v[4];
    TrackingStats *stats = sample_args(args, nargs, v);
    if (!stats)
        return NULL;
    int changed = mb_advance(self, v[0], v[1], v[2]);
    mb_outputs o = mb_read(self);
    tracking_add(stats, self->x[5], self->x[10], o.ay, o.fyf, v[3]);
    return PyBool_FromLong(changed);
}

/* As SingleTrack.run_ticks, with the reference's denominator l·(1 + kus·vx²) at each tick's speed (vx is MB's,
 * read before the tick's step as canhil.ecu.vehicle_ecu's tick reads it); stops after a tick that ends in an
 * event. */
static PyObject *MultiBody_run_ticks(MultiBody *self, PyObject *args) {
    long long t_ns, last_ns, tick_ns;
    double dt, eps, l, kus;
    PyObject *rows, *stats;
    if (!PyArg_ParseTuple(args, "LLLddOddO!:run_ticks", &t_ns, &last_ns, &tick_ns, &dt, &eps, &rows, &l, &kus,
                          &TrackingStatsType, &stats))
        return NULL;
    if (tick_ns <= 0) {
        PyErr_SetString(PyExc_ValueError, "run_ticks: the tick must be positive");
        return NULL;
    }
    Py_ssize_t n;
    segment_t *seg = read_segments(rows, &n);
    if (!seg)
        return NULL;
    for (; t_ns <= last_ns && !self->event; t_ns += tick_ns) {
        double t = (double)t_ns / 1e9;
        if (t < self->t) {
            PyMem_Free(seg);
            PyErr_SetString(PyExc_ValueError, "run_ticks: a tick before the plant's time (it cannot go backwards)");
            return NULL;
        }
        double vx = self->x[3];
        double r_ref = vx * steer_at(seg, n, t) / (l * (1.0 + kus * vx * vx));
        mb_advance(self, t, dt, eps);
        mb_outputs o = mb_read(self);
        tracking_add((TrackingStats *)stats, self->x[5], self->x[10], o.ay, o.fyf, r_ref);
    }
    PyMem_Free(seg);
    return PyLong_FromLongLong(t_ns);
}

static PyMethodDef MultiBody_methods[] = {
    {"advance", (PyCFunction)MultiBody_advance, METH_VARARGS,
     "advance(t, dt, eps) -> changed: as SingleTrack.advance; after an event only the time moves."},
    {"advance_sample", (PyCFunction)(void (*)(void))MultiBody_advance_sample, METH_FASTCALL,
     "advance_sample(t, dt, eps, r_ref, stats) -> changed: as SingleTrack.advance_sample."},
    {"run_ticks", (PyCFunction)MultiBody_run_ticks, METH_VARARGS,
     "run_ticks(t_ns, last_ns, tick_ns, dt, eps, steering, l, kus, stats) -> the next tick's time: as "
     "SingleTrack.run_ticks with the reference vx * steering(t) / (l * (1 + kus * vx * vx)) at each tick's vx; "
     "it stops after the tick in which an event happened."},
    {"snapshot", (PyCFunction)MultiBody_snapshot, METH_O,
     "snapshot(delta_cmd) -> the fields of canhil.vehicle.plant.PlantOutputs in order."},
    {"body", (PyCFunction)MultiBody_body, METH_NOARGS,
     "body() -> (roll, pitch, Fz left front, right front, left rear, right rear): rad, N."},
    {NULL, NULL, 0, NULL},
};

static PyGetSetDef MultiBody_getset[] = {
    {"state", (getter)MultiBody_get_state, (setter)MultiBody_set_state,
     "the 29 states of vehicle_dynamics_mb and the speed controller's integral", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

#define MB_MEMBER(name, flags, doc) {#name, T_DOUBLE, offsetof(MultiBody, name), flags, doc}
static PyMemberDef MultiBody_members[] = {
    MB_MEMBER(target, 0, "road-wheel angle the actuator follows (already clipped), rad"),
    MB_MEMBER(t, 0, "time, s"),
    {"vx", T_DOUBLE, offsetof(MultiBody, x) + 3 * sizeof(double), READONLY, "longitudinal speed (state x4), m/s"},
    MB_MEMBER(event_t, READONLY, "when the state left the valid range, s"),
    MB_MEMBER(steer_lag, READONLY, "actuator lag, s"),
    MB_MEMBER(steer_rate, READONLY, "actuator rate limit (the combined one), rad/s"),
    MB_MEMBER(v0, READONLY, "the speed profile's speed at t = 0, m/s"),
    MB_MEMBER(accel, READONLY, "the speed profile's acceleration, m/s^2"),
    MB_MEMBER(kp, READONLY, "the speed controller's proportional gain, 1/s"),
    MB_MEMBER(ki, READONLY, "the speed controller's integral gain, 1/s^2"),
    MB_MEMBER(min_vx, READONLY, "the lowest speed of the valid range, m/s"),
    {"event", T_INT, offsetof(MultiBody, event), READONLY,
     "0, or why the state left the valid range: 1 not finite, 2 too slow, 3 wheel lift-off, 4 wheel backwards"},
    {"event_wheel", T_INT, offsetof(MultiBody, event_wheel), READONLY, "the wheel of the event (0..3: LF RF LR RR)"},
    {NULL, 0, 0, 0, NULL},
};

static PyTypeObject MultiBodyType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "canhil._core.MultiBody",
    .tp_doc = PyDoc_STR("State and RK4 integration of the CommonRoad multi-body plant (see canhil.vehicle.multibody)."),
    .tp_basicsize = sizeof(MultiBody),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)MultiBody_init,
    .tp_methods = MultiBody_methods,
    .tp_members = MultiBody_members,
    .tp_getset = MultiBody_getset,
};

static PyObject *mb_parameter_names(void) {
    PyObject *out = PyTuple_New(MB_N_FIELDS);
    if (!out)
        return NULL;
    for (Py_ssize_t i = 0; i < MB_N_FIELDS; i++) {
        PyObject *s = PyUnicode_FromString(MB_FIELDS[i].name);
        if (!s) {
            Py_DECREF(out);
            return NULL;
        }
        PyTuple_SET_ITEM(out, i, s);
    }
    return out;
}

/* --------------------------------------------------------------------------------------------------------- */

static PyMethodDef core_methods[] = {
    {"frame_bits", py_frame_bits, METH_O,
     "frame_bits(frame) -> (exact bits, arbitration key) of a classical Frame: stuffing SOF..CRC, the fixed "
     "tail and the 3-bit intermission."},
    {"frame_length", (PyCFunction)(void (*)(void))py_frame_length, METH_FASTCALL,
     "frame_length(can_id, extended, remote, dlc, data) -> frame_bits' exact bits, from the fields."},
    {"wire_bits", py_wire_bits, METH_O,
     "wire_bits(frame) -> the frame on the bus, SOF through intermission (acknowledged), as '0'/'1'."},
    {"crc15", py_crc15, METH_O, "crc15(bits) -> CRC-15 (CAN) of a sequence of bits 0/1, register from 0."},
    {"arbitration_key", (PyCFunction)(void (*)(void))py_arbitration_key, METH_VARARGS | METH_KEYWORDS,
     "arbitration_key(can_id, extended=False, remote=False) -> the arbitration bits as an integer (smaller wins)."},
    {"tally", core_tally, METH_VARARGS,
     "tally(monitor, records) -> the delivered records; every record counted in the BusMonitor"},
    {"tyre_force", py_tyre_force, METH_VARARGS,
     "tyre_force(model, coef, fmax, alpha) -> lateral force (N) of tyre model 0 (Fiala) or 1 (Pacejka)."},
    {"steering", py_steering, METH_VARARGS,
     "steering(segments, t) -> the sum of the segments (kind, a, b, c, d, e) at t: kind 0 a sine (start, period, "
     "amplitude, periods), 1 a step (start, amplitude), 2 a chirp (start, end, amplitude, f0, f1)."},
    {"mb_derivatives", py_mb_derivatives, METH_VARARGS,
     "mb_derivatives(params, x, u_steer, u_accel) -> the 29 derivatives of vehiclemodels' vehicle_dynamics_mb at "
     "state x (|vx| >= 0.1 m/s), inputs as the library takes them, parameters in MB_PARAMETERS order."},
    {"actuator_step", py_actuator_step, METH_VARARGS,
     "actuator_step(delta, target, h, lag, rate) -> road-wheel angle after h s of "
     "dδ/dt = clip((target − δ)/lag, ±rate), solved exactly."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef core_module = {
    PyModuleDef_HEAD_INIT, "canhil._core",
    "The compiled inner loops of canhil: CAN frame bits, the bus engine, restbus schedule and statistics, the tyre "
    "models and the plant's RK4 step.", -1,
    core_methods,
};

PyMODINIT_FUNC PyInit__core(void) {
    crc15_table();
    stuff_table();
    if (PyType_Ready(&SingleTrackType) < 0 || PyType_Ready(&MultiBodyType) < 0 || PyType_Ready(&TrackingStatsType) < 0 || PyType_Ready(&RecordType) < 0 ||
        PyType_Ready(&EngineType) < 0 || PyType_Ready(&ScheduleType) < 0 || PyType_Ready(&ResponseType) < 0 || PyType_Ready(&LoadType) < 0)
        return NULL;
    PyObject *math = PyImport_ImportModule("math");
    CEIL = math ? PyObject_GetAttrString(math, "ceil") : NULL;
    Py_XDECREF(math);
    STR_MESSAGES = PyUnicode_InternFromString("messages");
    STR_LOAD = PyUnicode_InternFromString("load");
    STR_COUNTER = PyUnicode_InternFromString("counter");
    STR_COUNTS = PyUnicode_InternFromString("counts");
    STR_RESPONSE = PyUnicode_InternFromString("response");
    STR_LOST = PyUnicode_InternFromString("lost");
    STR_MESSAGE_FOR = PyUnicode_InternFromString("_message_for");
    STR_DATA_KIND = PyUnicode_InternFromString("data");
    STR_REMOTE_KIND = PyUnicode_InternFromString("remote");
    STR_NAME = PyUnicode_InternFromString("name");
    if (!CEIL || !STR_MESSAGES || !STR_LOAD || !STR_COUNTER || !STR_COUNTS || !STR_RESPONSE || !STR_LOST ||
        !STR_MESSAGE_FOR || !STR_DATA_KIND || !STR_REMOTE_KIND || !STR_NAME)
        return NULL;
    STR_WITH_DATA = PyUnicode_InternFromString("with_data");
    STR_REMOTE_ATTR = PyUnicode_InternFromString("remote");
    if (!STR_WITH_DATA || !STR_REMOTE_ATTR)
        return NULL;
    STR_TAKE = PyUnicode_InternFromString("take");
    STR_PEEK = PyUnicode_InternFromString("peek");
    STR_ERROR_FRAME_BITS = PyUnicode_InternFromString("error_frame_bits");
    STR_CHARGE = PyUnicode_InternFromString("_charge");
    STR_NO_NODE = PyUnicode_InternFromString("_no_node");
    STR_EXACT = PyUnicode_InternFromString("exact");
    STR_LENGTH = PyUnicode_InternFromString("length");
    STR_TAG = PyUnicode_InternFromString("tag");
    if (!STR_TAKE || !STR_PEEK || !STR_ERROR_FRAME_BITS || !STR_CHARGE || !STR_NO_NODE || !STR_EXACT || !STR_LENGTH ||
        !STR_TAG)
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
    Py_INCREF(&MultiBodyType);
    Py_INCREF(&TrackingStatsType);
    Py_INCREF(&RecordType);
    Py_INCREF(&EngineType);
    Py_INCREF(&ScheduleType);
    Py_INCREF(&ResponseType);
    Py_INCREF(&LoadType);
    if (PyModule_AddObject(m, "SingleTrack", (PyObject *)&SingleTrackType) < 0 ||
        PyModule_AddObject(m, "TrackingStats", (PyObject *)&TrackingStatsType) < 0 ||
        PyModule_AddObject(m, "MultiBody", (PyObject *)&MultiBodyType) < 0 ||
        PyModule_AddObject(m, "MB_PARAMETERS", mb_parameter_names()) < 0 ||
        PyModule_AddObject(m, "FrameRecord", (PyObject *)&RecordType) < 0 ||
        PyModule_AddObject(m, "Engine", (PyObject *)&EngineType) < 0 ||
        PyModule_AddObject(m, "Schedule", (PyObject *)&ScheduleType) < 0 ||
        PyModule_AddObject(m, "Response", (PyObject *)&ResponseType) < 0 ||
        PyModule_AddObject(m, "Load", (PyObject *)&LoadType) < 0 ||
        PyModule_AddIntConstant(m, "TYRE_FIALA", TYRE_FIALA) < 0 ||
        PyModule_AddIntConstant(m, "TYRE_PACEJKA", TYRE_PACEJKA) < 0 ||
        PyModule_AddObject(m, "PACEJKA_SHAPE", PyFloat_FromDouble(PACEJKA_SHAPE)) < 0 ||
        PyModule_AddStringConstant(m, "SOURCE_SHA256", SOURCE_SHA256) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
