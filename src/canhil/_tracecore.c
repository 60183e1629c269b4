/* canhil._tracecore: the per-line loop of reading and decoding a candump log, and nothing else.
 *
 * Python's cost per line (a regular expression, a tuple, a formatter call, repr of floats) is most of the time
 * of `canhil trace decode` and `trace review` on a long log; here a chunk of log text is walked once.
 *
 * - The plain candump -L data frame line, `(digits.digits) channel ID#HEX`, is recognised exactly as the
 *   grammar of canhil.bus.candump describes it (see `scan_plain`); every other line is handed back by its
 *   number to the Python parser, which checks everything and gives the reason of a bad line.
 * - Formatter: a plain line of a message the Python side describes (canhil.trace.decode) becomes its output
 *   line: `cantools decode --single-line` text or a JSON object. Physical values are `raw * scale + offset`
 *   with cantools' operands (ints stay ints), floats written as Python's repr writes them.
 * - plain_frames: the plain lines of a chunk as canhil.bus.candump.LogFrame tuples (for the review).
 *
 * The E2E CRC is the table walk of canhil.codec.e2e, with the table and the Data ID's start value that
 * module computes, so the CRC algorithm itself exists only there.
 */

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#ifndef SOURCE_SHA256 /* set by setup.py: the SHA-256 of this file, checked by canhil.compiled */
#define SOURCE_SHA256 ""
#endif

#include <structmember.h>

#include <stdint.h>
#include <string.h>

#define MAX_STAMP_DIGITS 12 /* canhil.bus.candump.MAX_SECONDS_DIGITS */
#define CAN_SFF_MASK 0x7FFu
#define CAN_EFF_MASK 0x1FFFFFFFu

/* ---------------------------------------------------------------------------------------------------------
 * The plain line
 */

typedef struct {
    const char *stamp; /* the timestamp's digits (JSON: without candump's leading zeros) */
    Py_ssize_t stamp_n;
    const char *chan;
    Py_ssize_t chan_n;
    const char *ident;
    int ident_n;
    const char *hex;
    Py_ssize_t hex_n;
    const char *head_end; /* the line without its trailing blanks and line end, as str.rstrip leaves it */
} plain_t;

static inline int is_digit(char c) { return c >= '0' && c <= '9'; }
static inline int is_upper_hex(char c) { return is_digit(c) || (c >= 'A' && c <= 'F'); }
static inline int is_hex(char c) { return is_upper_hex(c) || (c >= 'a' && c <= 'f'); }
static inline int hex_value(char c) { return c <= '9' ? c - '0' : (c | 0x20) - 'a' + 10; }

/* Is the line [p, nl) (nl: its "\n") the plain data frame line? The same as canhil.bus.candump's grammar:
 * "(" 1..12 digits "." digits ")" " " channel " " (3 | 8 uppercase hex digits) "#" hex digits, then only
 * spaces or tabs and an optional "\r". The channel is printable ASCII without spaces, or exactly `channel`
 * when one is given. With `json` (fields copied into JSON text): no '"' or '\' in the channel, uppercase hex
 * data, and the timestamp without leading zeros. */
static int scan_plain(const char *p, const char *nl, int json, const char *channel, Py_ssize_t channel_n,
                      plain_t *f) {
    const char *s = p;
    if (s >= nl || *s++ != '(')
        return 0;
    const char *d0 = s;
    while (s < nl && is_digit(*s))
        s++;
    if (s == d0 || s - d0 > MAX_STAMP_DIGITS || s >= nl || *s++ != '.')
        return 0;
    const char *f0 = s;
    while (s < nl && is_digit(*s))
        s++;
    if (s == f0 || s >= nl || *s != ')')
        return 0;
    const char *stamp = d0;
    if (json)
        while (*stamp == '0' && is_digit(stamp[1]))
            stamp++;
    f->stamp = stamp;
    f->stamp_n = s - stamp;
    s++;
    if (s >= nl || *s++ != ' ')
        return 0;
    f->chan = s;
    if (channel != NULL) {
        if (nl - s < channel_n || memcmp(s, channel, (size_t)channel_n) != 0)
            return 0;
        s += channel_n;
    } else {
        while (s < nl && *s >= '!' && *s <= '~' && !(json && (*s == '"' || *s == '\\')))
            s++;
        if (s == f->chan)
            return 0;
    }
    f->chan_n = s - f->chan;
    if (s >= nl || *s++ != ' ')
        return 0;
    int n = 0;
    while (n < 8 && s + n < nl && is_upper_hex(s[n]))
        n++;
    if (n >= 3 && s + 3 < nl && s[3] == '#')
        f->ident_n = 3;
    else if (n == 8 && s + 8 < nl && s[8] == '#')
        f->ident_n = 8;
    else
        return 0;
    f->ident = s;
    s += f->ident_n + 1;
    f->hex = s;
    if (json)
        while (s < nl && is_upper_hex(*s))
            s++;
    else
        while (s < nl && is_hex(*s))
            s++;
    f->hex_n = s - f->hex;
    f->head_end = s;
    while (s < nl && (*s == ' ' || *s == '\t'))
        s++;
    if (s < nl && *s == '\r')
        s++;
    return s == nl;
}

static uint32_t ident_value(const plain_t *f) {
    uint32_t v = 0;
    for (int i = 0; i < f->ident_n; i++)
        v = v << 4 | (uint32_t)hex_value(f->ident[i]);
    return v;
}

/* The text of a chunk as UTF-8 (for an ASCII str: its own buffer, no copy). */
static const char *chunk_text(PyObject *text, Py_ssize_t *n) {
    if (!PyUnicode_Check(text)) {
        PyErr_SetString(PyExc_TypeError, "chunk must be a str");
        return NULL;
    }
    return PyUnicode_AsUTF8AndSize(text, n);
}

/* ---------------------------------------------------------------------------------------------------------
 * An output buffer: the bytes object that is handed on, written in place (no copy of the output)
 */

/* The output is handed on in bytes objects of about this size, each made when the one before has been
 * written: malloc maps a block of more than 128 kB afresh for each (a page fault per 4 kB written, a tenth of
 * the time of decoding), and a chunk's output made all at once grows the heap, which is given back to the
 * system after each chunk and faulted in again. */
#define PIECE_BYTES (64 * 1024)

typedef struct {
    PyObject *bytes; /* NULL until the first reserve */
    char *p;
    Py_ssize_t n, cap;
} buf_t;

static int reserve(buf_t *b, Py_ssize_t more) {
    if (b->n + more <= b->cap)
        return 0;
    Py_ssize_t cap = b->cap ? b->cap : more;
    while (cap < b->n + more)
        cap *= 2;
    if (b->bytes == NULL)
        b->bytes = PyBytes_FromStringAndSize(NULL, cap);
    else if (_PyBytes_Resize(&b->bytes, cap) < 0)
        b->bytes = NULL; /* and freed */
    if (b->bytes == NULL) {
        b->n = b->cap = 0;
        return -1;
    }
    b->p = PyBytes_AS_STRING(b->bytes);
    b->cap = cap;
    return 0;
}

/* The bytes written (a new reference; the buffer is empty after); NULL on error. The object keeps its whole
 * allocation, only its size is set to what was written: every piece then has the same allocation, which the
 * allocator reuses for the next one. Shrinking each piece (realloc) left a hole the next one did not fit in,
 * so the heap grew at its top and was given back to the system over and over (a page fault per 4 kB: the
 * text output made 4 200 faults per 1 M lines, 0.04 s of system time, the JSON output 1 900). */
static PyObject *take(buf_t *b) {
    PyObject *out = b->bytes;
    if (out == NULL) {
        out = PyBytes_FromStringAndSize(NULL, 0);
    } else {
        Py_SET_SIZE(out, b->n); /* a new object nobody else has seen: its hash is not computed yet */
        PyBytes_AS_STRING(out)[b->n] = '\0';
    }
    *b = (buf_t){0};
    return out;
}

static void discard(buf_t *b) {
    Py_XDECREF(b->bytes);
    *b = (buf_t){0};
}

/* callers reserve first: put() does not check */
#define PUT_LITERAL(b, text) put((b), (text), (Py_ssize_t)sizeof(text) - 1)
static inline void put(buf_t *b, const char *s, Py_ssize_t n) {
    /* Most texts are short (a stamp, a channel, a line's data): the first and the last bytes in fixed-size
     * moves that overlap, which the compiler writes as loads and stores, instead of a call to memcpy */
    char *d = b->p + b->n;
    if (n > 16 && n <= 64) {
        char head[32], tail[32];
        Py_ssize_t k = n < 32 ? 16 : 32;
        memcpy(head, s, 16);
        memcpy(tail + 16, s + n - 16, 16);
        if (k == 32) {
            memcpy(head + 16, s + 16, 16);
            memcpy(tail, s + n - 32, 16);
            memcpy(d, head, 32);
            memcpy(d + n - 32, tail, 32);
        } else {
            memcpy(d, head, 16);
            memcpy(d + n - 16, tail + 16, 16);
        }
    } else if (n >= 8 && n <= 16) {
        uint64_t head, tail;
        memcpy(&head, s, 8);
        memcpy(&tail, s + n - 8, 8);
        memcpy(d, &head, 8);
        memcpy(d + n - 8, &tail, 8);
    } else if (n >= 4 && n < 8) {
        uint32_t head, tail;
        memcpy(&head, s, 4);
        memcpy(&tail, s + n - 4, 4);
        memcpy(d, &head, 4);
        memcpy(d + n - 4, &tail, 4);
    } else if (n < 4) {
        for (Py_ssize_t i = 0; i < n; i++)
            d[i] = s[i];
    } else {
        memcpy(d, s, (size_t)n);
    }
    b->n += n;
}

/* Texts the formatter keeps (names, units, labels, cached numbers, the pieces of a message's line) have
 * PADDING readable bytes after their end: such a text is copied in one or two fixed 32-byte moves, past its
 * end, with one test of its length (put's size cases cost a fifth of writing the signals); the next text
 * overwrites the excess. SLACK, added to every reserve, covers the at most 32 bytes written past a line's
 * end and the fixed texts around a JSON line that max_line leaves out. */
#define PADDING 64
#define SLACK 128
static inline void put_padded(buf_t *b, const char *s, Py_ssize_t n) {
    char *d = b->p + b->n;
    if (n <= 32)
        memcpy(d, s, 32);
    else if (n <= 64)
        memcpy(d, s, 64);
    else
        memcpy(d, s, (size_t)n);
    b->n += n;
}

static void put_u64(buf_t *b, uint64_t v) {
    char tmp[24 + PADDING];
    int i = 24;
    do {
        tmp[--i] = (char)('0' + v % 10);
        v /= 10;
    } while (v);
    put_padded(b, tmp + i, 24 - i);
}

static void put_i128(buf_t *b, __int128 v) {
    if (v >= 0 && v <= (__int128)UINT64_MAX) { /* the usual case, without 128-bit divisions */
        put_u64(b, (uint64_t)v);
        return;
    }
    if (v < 0 && v >= -(__int128)UINT64_MAX) {
        PUT_LITERAL(b, "-");
        put_u64(b, (uint64_t)-v);
        return;
    }
    char tmp[48];
    int i = sizeof tmp;
    unsigned __int128 u = v < 0 ? -(unsigned __int128)v : (unsigned __int128)v;
    do {
        tmp[--i] = (char)('0' + (int)(u % 10));
        u /= 10;
    } while (u);
    if (v < 0)
        tmp[--i] = '-';
    put(b, tmp + i, (Py_ssize_t)sizeof tmp - i);
}

/* ---------------------------------------------------------------------------------------------------------
 * Formatter: messages described by canhil.trace.decode
 */

enum { IDENTITY = 0, INTEGER = 1, FLOAT = 2 };

typedef struct {
    int64_t raw;
    char *text;
    Py_ssize_t n;
} label_t;

/* The text of a float value by its raw value, direct-mapped: repr of a float is the dearest step of decoding
 * a log, and a recorded signal comes back to its values. Allocated for a signal when a frame first needs it,
 * at most MAX_CACHES of them per formatter (memory stays bounded on a DBC with thousands of signals). */
#define CACHE_SLOTS 4096
#define MAX_CACHES 256 /* 40 MB */
typedef struct {
    uint64_t bits; /* the signal's bits */
    uint8_t n;     /* 0: empty */
    char text[31];
} cached_t;

typedef struct {
    int big_endian, shift, length, is_signed, kind;
    cached_t *cache;           /* FLOAT: CACHE_SLOTS texts, or NULL */
    int cache_tried;
    int64_t iscale, ioffset;   /* INTEGER; FLOAT with an int operand (flags below) */
    double fscale, foffset;    /* FLOAT */
    int scale_is_int, offset_is_int;
    char *prefix, *unit;       /* ", Name: " and " unit" (text), ",\"Name\":" and "" (JSON); no separator
                                  in the prefix of a message's first signal */
    Py_ssize_t prefix_n, unit_n;
    label_t *labels;           /* sorted by raw value */
    Py_ssize_t nlabels;
} sig_t;

/* What the formatter does with a plain line of a message of the right length */
enum {
    CHECKED = 0, /* nothing: the line takes the checked path */
    HANDLED = 1, /* decodes it (if its CRC is right) */
    REFUSED = 2, /* writes the text cantools' decode gives every frame of the message, its error */
};

typedef struct {
    uint32_t id;
    int extended, kind, length, crc;
    long long refused;         /* REFUSED frames written */
    uint8_t crc_start;
    char *open, *mid;          /* text: "Name(" ; JSON: ",\"id\":..,\"data\":\"" and "\",\"message\":..{";
                                  REFUSED: all of the text after " :: " and "" (text); the same opening and
                                  the rest of the object after the data (JSON) */
    Py_ssize_t open_n, mid_n;
    sig_t *sigs;
    int nsigs;
} msg_t;

typedef struct {
    PyObject_HEAD
    int json;
    int ascii;                 /* every text from the DBC is ASCII: so is every output */
    int checked_only;          /* JSON, and the channel given has a '"' or '\': every line takes the checked
                                  path, which writes the escapes (scan_plain's test, made once) */
    char *channel;
    Py_ssize_t channel_n;
    msg_t *msgs;
    Py_ssize_t nmsgs;
    msg_t *standard[CAN_SFF_MASK + 1];
    msg_t **extended;          /* sorted by id */
    Py_ssize_t nextended;
    uint8_t crc_table[256];
    Py_ssize_t max_line;       /* the longest output line a frame can give, but for its head */
    int caches;                /* float text caches allocated */
    long long decoded, unknown;
} Formatter;

static char *copy_text(PyObject *obj, Py_ssize_t *n, int *ascii) {
    const char *s = PyUnicode_AsUTF8AndSize(obj, n);
    if (s == NULL)
        return NULL;
    if (!PyUnicode_IS_ASCII(obj))
        *ascii = 0;
    char *out = PyMem_Calloc((size_t)*n + PADDING, 1);
    if (out == NULL) {
        PyErr_NoMemory();
        return NULL;
    }
    memcpy(out, s, (size_t)*n);
    return out;
}

static int label_cmp(const void *a, const void *b) {
    int64_t x = ((const label_t *)a)->raw, y = ((const label_t *)b)->raw;
    return (x > y) - (x < y);
}

/* (big_endian, shift, length, signed, kind, scale, offset, prefix, unit, labels: dict[int, str]) */
static int read_signal(Formatter *self, PyObject *spec, sig_t *s) {
    PyObject *scale, *offset, *prefix, *unit, *labels;
    if (!PyArg_ParseTuple(spec, "piipiOOUUO!;signal spec", &s->big_endian, &s->shift, &s->length,
                          &s->is_signed, &s->kind, &scale, &offset, &prefix, &unit, &PyDict_Type, &labels) ||
        !(s->prefix = copy_text(prefix, &s->prefix_n, &self->ascii)) ||
        !(s->unit = copy_text(unit, &s->unit_n, &self->ascii)))
        return -1;
    if (s->length < 1 || s->length > 64 || s->shift < 0 || s->shift + s->length > 64 || s->kind < 0 ||
        s->kind > FLOAT) {
        PyErr_SetString(PyExc_ValueError, "signal does not fit in 64 bits");
        return -1;
    }
    s->scale_is_int = PyLong_Check(scale);
    s->offset_is_int = PyLong_Check(offset);
    if (s->kind == INTEGER && !(s->scale_is_int && s->offset_is_int)) {
        PyErr_SetString(PyExc_ValueError, "an integer scaling needs int operands");
        return -1;
    }
    if (s->scale_is_int) {
        s->iscale = PyLong_AsLongLong(scale);
        s->fscale = (double)s->iscale;
    } else {
        s->fscale = PyFloat_AsDouble(scale);
    }
    if (s->offset_is_int) {
        s->ioffset = PyLong_AsLongLong(offset);
        s->foffset = (double)s->ioffset;
    } else {
        s->foffset = PyFloat_AsDouble(offset);
    }
    if (PyErr_Occurred())
        return -1;
    Py_ssize_t pos = 0, i = 0;
    PyObject *key, *value;
    s->nlabels = PyDict_GET_SIZE(labels);
    s->labels = PyMem_Calloc((size_t)s->nlabels + 1, sizeof(label_t));
    if (s->labels == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    while (PyDict_Next(labels, &pos, &key, &value)) {
        label_t *l = &s->labels[i++];
        l->raw = PyLong_AsLongLong(key);
        if ((l->raw == -1 && PyErr_Occurred()) || !PyUnicode_Check(value) ||
            !(l->text = copy_text(value, &l->n, &self->ascii)))
            return -1;
    }
    qsort(s->labels, (size_t)s->nlabels, sizeof(label_t), label_cmp);
    return 0;
}

/* (id, extended, kind, length, crc_start or -1, open, mid, signals) */
static int read_message(Formatter *self, PyObject *spec, msg_t *m) {
    PyObject *open, *mid, *sigs;
    unsigned long id;
    int crc;
    if (!PyArg_ParseTuple(spec, "kpiiiUUO!;message spec", &id, &m->extended, &m->kind, &m->length, &crc, &open,
                          &mid, &PyList_Type, &sigs) ||
        !(m->open = copy_text(open, &m->open_n, &self->ascii)) || !(m->mid = copy_text(mid, &m->mid_n, &self->ascii)))
        return -1;
    if (id > (m->extended ? CAN_EFF_MASK : CAN_SFF_MASK) || m->kind < CHECKED || m->kind > REFUSED ||
        (m->kind != CHECKED && (m->length < 0 || m->length > 8)) || crc > 255 ||
        (m->kind == REFUSED && PyList_GET_SIZE(sigs) != 0)) {
        PyErr_SetString(PyExc_ValueError, "message identifier, kind or length out of range");
        return -1;
    }
    m->id = (uint32_t)id;
    m->crc = crc >= 0;
    m->crc_start = (uint8_t)(crc >= 0 ? crc : 0);
    m->nsigs = (int)PyList_GET_SIZE(sigs);
    m->sigs = PyMem_Calloc((size_t)m->nsigs + 1, sizeof(sig_t));
    if (m->sigs == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    Py_ssize_t longest = m->open_n + m->mid_n + 2 * m->length + 64;
    for (int i = 0; i < m->nsigs; i++) {
        sig_t *s = &m->sigs[i];
        if (read_signal(self, PyList_GET_ITEM(sigs, i), s) < 0)
            return -1;
        Py_ssize_t widest = 48; /* a number */
        for (Py_ssize_t k = 0; k < s->nlabels; k++)
            if (s->labels[k].n > widest)
                widest = s->labels[k].n;
        longest += s->prefix_n + s->unit_n + widest;
    }
    if (longest > self->max_line)
        self->max_line = longest;
    return 0;
}

static int id_cmp(const void *a, const void *b) {
    uint32_t x = (*(msg_t *const *)a)->id, y = (*(msg_t *const *)b)->id;
    return (x > y) - (x < y);
}

static void Formatter_clear_specs(Formatter *self) {
    for (Py_ssize_t i = 0; i < self->nmsgs; i++) {
        msg_t *m = &self->msgs[i];
        PyMem_Free(m->open);
        PyMem_Free(m->mid);
        for (int k = 0; m->sigs && k < m->nsigs; k++) {
            sig_t *s = &m->sigs[k];
            PyMem_Free(s->prefix);
            PyMem_Free(s->unit);
            for (Py_ssize_t j = 0; s->labels && j < s->nlabels; j++)
                PyMem_Free(s->labels[j].text);
            PyMem_Free(s->labels);
            PyMem_Free(s->cache);
        }
        PyMem_Free(m->sigs);
    }
    PyMem_Free(self->msgs);
    PyMem_Free(self->extended);
    PyMem_Free(self->channel);
    self->msgs = NULL;
    self->extended = NULL;
    self->channel = NULL;
    self->nmsgs = 0;
}

static void Formatter_dealloc(Formatter *self) {
    Formatter_clear_specs(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Formatter_init(Formatter *self, PyObject *args, PyObject *kwds) {
    static char *names[] = {"messages", "crc_table", "json", "channel", NULL};
    PyObject *messages, *channel = Py_None;
    Py_buffer table;
    int json;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "O!y*p|O", names, &PyList_Type, &messages, &table, &json, &channel))
        return -1;
    Formatter_clear_specs(self);
    memset(self->standard, 0, sizeof self->standard);
    self->json = json;
    self->ascii = 1;
    self->checked_only = 0;
    self->max_line = 0;
    self->caches = 0;
    self->decoded = self->unknown = 0;
    int ok = table.len == 256;
    if (ok)
        memcpy(self->crc_table, table.buf, 256);
    PyBuffer_Release(&table);
    if (!ok) {
        PyErr_SetString(PyExc_ValueError, "crc_table must have 256 bytes");
        return -1;
    }
    if (channel != Py_None) {
        int ascii = 1;
        if (!PyUnicode_Check(channel) || !(self->channel = copy_text(channel, &self->channel_n, &ascii)))
            return -1;
        self->checked_only = json && strpbrk(self->channel, "\"\\") != NULL;
    }
    self->nmsgs = PyList_GET_SIZE(messages);
    self->msgs = PyMem_Calloc((size_t)self->nmsgs + 1, sizeof(msg_t));
    self->extended = PyMem_Calloc((size_t)self->nmsgs + 1, sizeof(msg_t *));
    if (self->msgs == NULL || self->extended == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    for (Py_ssize_t i = 0; i < self->nmsgs; i++) {
        msg_t *m = &self->msgs[i];
        if (read_message(self, PyList_GET_ITEM(messages, i), m) < 0)
            return -1;
        if (m->extended)
            self->extended[self->nextended++] = m;
        else
            self->standard[m->id] = m;
    }
    qsort(self->extended, (size_t)self->nextended, sizeof(msg_t *), id_cmp);
    return 0;
}

static msg_t *find(Formatter *self, uint32_t id, int extended) {
    if (!extended)
        return id <= CAN_SFF_MASK ? self->standard[id] : NULL;
    Py_ssize_t lo = 0, hi = self->nextended;
    while (lo < hi) {
        Py_ssize_t mid = (lo + hi) / 2;
        uint32_t v = self->extended[mid]->id;
        if (v == id)
            return self->extended[mid];
        if (v < id)
            lo = mid + 1;
        else
            hi = mid;
    }
    return NULL;
}

static const label_t *find_label(const sig_t *s, int64_t raw) {
    Py_ssize_t lo = 0, hi = s->nlabels;
    while (lo < hi) {
        Py_ssize_t mid = (lo + hi) / 2;
        int64_t v = s->labels[mid].raw;
        if (v == raw)
            return &s->labels[mid];
        if (v < raw)
            lo = mid + 1;
        else
            hi = mid;
    }
    return NULL;
}

static int put_float(Formatter *self, buf_t *b, sig_t *s, uint64_t bits, double x) {
    if (s->cache == NULL && !s->cache_tried) {
        s->cache_tried = 1;
        if (self->caches < MAX_CACHES && (s->cache = PyMem_Calloc(CACHE_SLOTS + 1, sizeof(cached_t))) != NULL)
            self->caches++;
    }
    cached_t *c = s->cache != NULL ? &s->cache[bits % CACHE_SLOTS] : NULL;
    if (c != NULL && c->n && c->bits == bits) {
        put_padded(b, c->text, c->n); /* the slot after the last is allocated as padding */
        return 0;
    }
    char *text = PyOS_double_to_string(x, 'r', 0, Py_DTSF_ADD_DOT_0, NULL);
    if (text == NULL)
        return -1;
    size_t n = strlen(text);
    put(b, text, (Py_ssize_t)n);
    if (c != NULL && n <= sizeof c->text) {
        c->bits = bits;
        c->n = (uint8_t)n;
        memcpy(c->text, text, n);
    }
    PyMem_Free(text);
    return 0;
}

/* One signal's text after its name: the label of its raw value, else its physical value and unit. */
static int put_value(Formatter *self, buf_t *b, sig_t *s, uint64_t le, uint64_t be) {
    uint64_t bits = ((s->big_endian ? be : le) >> s->shift) & (s->length == 64 ? ~0ull : (1ull << s->length) - 1);
    int64_t raw;
    if (s->is_signed && s->length < 64 && bits >> (s->length - 1))
        raw = (int64_t)(bits | ~((1ull << s->length) - 1));
    else
        raw = (int64_t)bits;
    int negative = s->is_signed && raw < 0; /* an unsigned 64-bit raw value above 2**63 is not negative */
    if (s->nlabels && (negative || bits <= INT64_MAX)) {
        const label_t *l = find_label(s, raw);
        if (l != NULL) {
            put_padded(b, l->text, l->n);
            return 0;
        }
    }
    if (s->kind == IDENTITY) {
        if (negative)
            put_i128(b, raw);
        else
            put_u64(b, bits);
    } else {
        __int128 exact = negative ? (__int128)raw : (__int128)bits;
        if (s->kind == INTEGER) {
            put_i128(b, exact * s->iscale + s->ioffset);
        } else {
            /* Python: int * float converts the int; an int product stays exact until the float offset */
            double x = s->scale_is_int ? (double)(exact * s->iscale) : (double)exact * s->fscale;
            x += s->foffset;
            if (put_float(self, b, s, bits, x) < 0)
                return -1;
        }
    }
    if (s->unit_n) /* JSON and unitless signals: none */
        put_padded(b, s->unit, s->unit_n);
    return 0;
}

/* The payload of a plain line of `m`: 0 when it has the message's length and, if E2E-protected, its CRC. */
static int read_payload(const Formatter *self, const msg_t *m, const char *hex, Py_ssize_t hex_n, uint64_t *le,
                        uint64_t *be) {
    uint8_t data[8];
    if (hex_n != 2 * m->length)
        return -1;
    uint64_t l = 0, g = 0;
    for (int i = 0; i < m->length; i++) {
        data[i] = (uint8_t)(hex_value(hex[2 * i]) << 4 | hex_value(hex[2 * i + 1]));
        l |= (uint64_t)data[i] << (8 * i);
        g = g << 8 | data[i];
    }
    if (m->crc && m->length > 1) {
        uint8_t reg = m->crc_start;
        for (int i = 1; i < m->length; i++)
            reg = self->crc_table[reg ^ data[i]];
        if (reg != data[0])
            return -1;
    }
    *le = l;
    *be = g;
    return 0;
}

static int put_signals(Formatter *self, buf_t *b, const msg_t *m, uint64_t le, uint64_t be) {
    for (int k = 0; k < m->nsigs; k++) {
        sig_t *s = &m->sigs[k];
        put_padded(b, s->prefix, s->prefix_n);
        if (put_value(self, b, s, le, be) < 0)
            return -1;
    }
    return 0;
}

static PyObject *to_str(Formatter *self, const buf_t *b) {
    if (!self->ascii)
        return PyUnicode_DecodeUTF8(b->p, b->n, "strict");
    PyObject *out = PyUnicode_New(b->n, 127);
    if (out != NULL)
        memcpy(PyUnicode_DATA(out), b->p, (size_t)b->n);
    return out;
}

/* A line number as decimal digits, counted up in place (cheaper than writing the number for each line), with
 * the keys a JSON line has around it: `{"line":N,"timestamp":` is then one piece to copy. */
#define LINE_KEY "{\"line\":"
#define STAMP_KEY ",\"timestamp\":"
#define KEY_N(key) ((int)sizeof(key) - 1)
#define DIGITS_END (KEY_N(LINE_KEY) + 20) /* 20: the digits of any uint64_t */
typedef struct {
    char text[DIGITS_END + KEY_N(STAMP_KEY) + PADDING];
    int first; /* the digits are text[first..DIGITS_END), LINE_KEY is just before them */
} counter_t;

static void counter_set(counter_t *c, uint64_t v) {
    c->first = DIGITS_END;
    do {
        c->text[--c->first] = (char)('0' + v % 10);
        v /= 10;
    } while (v);
    memcpy(c->text + c->first - KEY_N(LINE_KEY), LINE_KEY, KEY_N(LINE_KEY));
    memcpy(c->text + DIGITS_END, STAMP_KEY, KEY_N(STAMP_KEY));
}

static void counter_next(counter_t *c) {
    int i = DIGITS_END - 1;
    while (i >= c->first && c->text[i] == '9')
        c->text[i--] = '0';
    if (i >= c->first) {
        c->text[i]++;
    } else {
        c->text[--c->first] = '1';
        memcpy(c->text + c->first - KEY_N(LINE_KEY), LINE_KEY, KEY_N(LINE_KEY));
    }
}

/* `{"line":N,"timestamp":` */
static inline void put_json_head(buf_t *b, const counter_t *c) {
    put_padded(b, c->text + c->first - KEY_N(LINE_KEY), DIGITS_END + KEY_N(STAMP_KEY) - c->first + KEY_N(LINE_KEY));
}

/* float() of the timestamp "digits.digits" in [s, end): exact powers of ten and a mantissa below 2**53 give
 * the correctly rounded value in one division (Clinger's fast path, as strtod takes it); other stamps go
 * through PyOS_string_to_double, which float() uses. -1 for a stamp too long to copy. */
static int seconds(const char *s, const char *end, double *out) {
    static const double exact[] = {1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,  1e8,  1e9,  1e10, 1e11,
                                   1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};
    uint64_t mantissa = 0;
    int digits = 0, fraction = -1;
    for (const char *p = s; p < end; p++) {
        if (*p == '.') {
            fraction = 0;
            continue;
        }
        if (mantissa || *p != '0')
            digits++;
        mantissa = mantissa * 10 + (uint64_t)(*p - '0');
        fraction += fraction >= 0;
        if (digits > 17)
            break;
    }
    if (digits <= 17 && mantissa <= (1ull << 53) && fraction >= 0 && fraction <= 22) {
        *out = (double)mantissa / exact[fraction];
        return 0;
    }
    char stamp[64];
    if (end - s >= (Py_ssize_t)sizeof stamp)
        return -1;
    memcpy(stamp, s, (size_t)(end - s));
    stamp[end - s] = 0;
    *out = PyOS_string_to_double(stamp, NULL, NULL); /* cannot fail on digits.digits */
    return 0;
}

/* Python's repr of the float of a timestamp "digits.digits" in [s, end) (how json.dumps writes it): with at
 * most 15 significant digits (DBL_DIG) and whole seconds, the digits themselves without the zeros before and
 * after (repr is the shortest text that reads back as the same double, and the double of a decimal of at most
 * 15 digits tells it from every other such decimal); else through float() and repr. */
static int put_stamp_repr(buf_t *b, const char *s, const char *end) {
    const char *dot = memchr(s, '.', (size_t)(end - s)), *last = end;
    while (s < dot && *s == '0')
        s++;
    while (last > dot + 1 && last[-1] == '0')
        last--;
    if (s < dot && (dot - s) + (last - dot - 1) <= 15) {
        put(b, s, last - s);
        if (last == dot + 1)
            PUT_LITERAL(b, "0");
        return 0;
    }
    double t;
    if (seconds(s, end, &t) < 0)
        return 1;
    char *text = PyOS_double_to_string(t, 'r', 0, Py_DTSF_ADD_DOT_0, NULL);
    if (text == NULL)
        return -1;
    put(b, text, (Py_ssize_t)strlen(text));
    PyMem_Free(text);
    return 0;
}

/* `,"channel":"<channel>"` (JSON: a channel with a '"' or '\' never gets here, see scan_plain and checked_only) */
static inline void put_json_channel(buf_t *b, const plain_t *f) {
    PUT_LITERAL(b, ",\"channel\":\"");
    put(b, f->chan, f->chan_n);
    PUT_LITERAL(b, "\"");
}

/* The output line of a plain line of a REFUSED message of the right length: what the checked path writes for
 * it, byte for byte (JSON: the timestamp as json.dumps writes its float). */
static int format_refused(Formatter *self, buf_t *b, const char *line, const plain_t *f, const counter_t *number,
                          msg_t *m) {
    Py_ssize_t head_n = f->head_end - line;
    if (reserve(b, head_n + f->chan_n + f->hex_n + self->max_line + SLACK) < 0)
        return -1;
    if (self->json) {
        Py_ssize_t start = b->n;
        put_json_head(b, number);
        int rc = put_stamp_repr(b, f->stamp, f->stamp + f->stamp_n);
        if (rc != 0) {
            b->n = start; /* rc 1: a stamp too long to read here, for the checked path */
            return rc < 0 ? -1 : 0;
        }
        put_json_channel(b, f);
        put_padded(b, m->open, m->open_n);
        put(b, f->hex, f->hex_n);
        put_padded(b, m->mid, m->mid_n);
    } else {
        put(b, line, head_n);
        PUT_LITERAL(b, " :: ");
        put_padded(b, m->open, m->open_n);
    }
    PUT_LITERAL(b, "\n");
    m->refused++;
    return 1;
}

/* Append the output line of a plain line to `b`: 1 if written, 0 if the line takes the checked path. */
static int format_line(Formatter *self, buf_t *b, const char *line, const plain_t *f, const counter_t *number) {
    if (self->checked_only)
        return 0;
    uint32_t id = ident_value(f);
    int extended = f->ident_n == 8;
    if (id > (extended ? CAN_EFF_MASK : CAN_SFF_MASK))
        return 0; /* flag bits: an error frame, or out of range */
    msg_t *m = find(self, id, extended);
    uint64_t le = 0, be = 0;
    if (m != NULL && m->kind == REFUSED)
        return f->hex_n == 2 * m->length ? format_refused(self, b, line, f, number, m) : 0;
    if (m != NULL && (m->kind != HANDLED || read_payload(self, m, f->hex, f->hex_n, &le, &be) < 0))
        return 0;
    if (m == NULL && (f->hex_n > 16 || f->hex_n & 1))
        return 0;
    Py_ssize_t head_n = f->head_end - line;
    if (reserve(b, head_n + f->stamp_n + f->chan_n + f->hex_n + self->max_line + SLACK) < 0)
        return -1;
    if (self->json) {
        put_json_head(b, number);
        put(b, f->stamp, f->stamp_n);
        put_json_channel(b, f);
        if (m == NULL) {
            PUT_LITERAL(b, ",\"id\":");
            put_u64(b, id);
            if (extended)
                PUT_LITERAL(b, ",\"extended\":true");
            else
                PUT_LITERAL(b, ",\"extended\":false");
            PUT_LITERAL(b, ",\"kind\":\"data\",\"data\":\"");
            put(b, f->hex, f->hex_n);
            PUT_LITERAL(b, "\",\"message\":null,\"signals\":null,\"nonfinite\":null,\"error\":null}\n");
            self->unknown++;
            return 1;
        }
        put_padded(b, m->open, m->open_n);
        put(b, f->hex, f->hex_n);
        put_padded(b, m->mid, m->mid_n);
        if (put_signals(self, b, m, le, be) < 0)
            return -1;
        PUT_LITERAL(b, "},\"nonfinite\":null,\"error\":null}\n");
    } else {
        put(b, line, head_n);
        PUT_LITERAL(b, " :: ");
        if (m == NULL) {
            char tmp[64];
            int n = snprintf(tmp, sizeof tmp, "Unknown frame id %u (0x%x)\n", id, id);
            put(b, tmp, n);
            self->unknown++;
            return 1;
        }
        put_padded(b, m->open, m->open_n);
        if (put_signals(self, b, m, le, be) < 0)
            return -1;
        PUT_LITERAL(b, ")\n");
    }
    self->decoded++;
    return 1;
}


/* An iterator over the output of one chunk of log text (see chunk_doc). */
typedef struct {
    PyObject_HEAD
    Formatter *formatter;
    PyObject *text;            /* the chunk (kept alive: `line` and `end` point into it) */
    const char *line, *end;    /* the next line to read */
    long long number;          /* its number */
    counter_t digits;          /* the same, as text */
    long long pending;         /* a line for the checked path, given after the output before it; -1: none */
} Chunk;

static void Chunk_dealloc(Chunk *self) {
    Py_XDECREF(self->formatter);
    Py_XDECREF(self->text);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* The next item: bytes of formatted lines, or the number of a line for the checked path; NULL at the end. */
static PyObject *Chunk_next(Chunk *self) {
    if (self->pending >= 0) {
        PyObject *n = PyLong_FromLongLong(self->pending);
        self->pending = -1;
        return n;
    }
    Formatter *fmt = self->formatter;
    buf_t out = {0}, *b = &out;
    plain_t f;
    while (self->line < self->end) {
        const char *line = self->line, *nl = memchr(line, '\n', (size_t)(self->end - line));
        int done = 0;
        if (nl != NULL && scan_plain(line, nl, fmt->json, fmt->channel, fmt->channel_n, &f)) {
            if ((b->cap == 0 && reserve(b, PIECE_BYTES + PIECE_BYTES / 4) < 0) ||
                (done = format_line(fmt, b, line, &f, &self->digits)) < 0) {
                discard(b);
                return NULL;
            }
        }
        long long number = self->number++;
        counter_next(&self->digits);
        self->line = nl != NULL ? nl + 1 : self->end;
        if (!done) {
            if (b->n == 0) {
                discard(b);
                return PyLong_FromLongLong(number);
            }
            self->pending = number;
            return take(b);
        }
        if (b->n >= PIECE_BYTES)
            return take(b);
    }
    if (b->n)
        return take(b);
    discard(b);
    return NULL;
}

static PyTypeObject ChunkType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "canhil._tracecore.Chunk",
    .tp_basicsize = sizeof(Chunk),
    .tp_dealloc = (destructor)Chunk_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The output of one chunk of log text, a piece at a time (Formatter.chunk).",
    .tp_iter = PyObject_SelfIter,
    .tp_iternext = (iternextfunc)Chunk_next,
};

PyDoc_STRVAR(chunk_doc,
             "chunk(text, first) -> iterator\n\n"
             "The output of the lines of a chunk of log text whose first line is number `first`: UTF-8 bytes "
             "(the output lines of consecutive lines, about 64 kB at a time) and, in their place, the numbers "
             "of the lines that take the checked path. Counts the frames it formats in `decoded` and `unknown`.");

static PyObject *Formatter_chunk(Formatter *self, PyObject *args) {
    PyObject *text;
    long long first;
    if (!PyArg_ParseTuple(args, "UL", &text, &first))
        return NULL;
    if (first < 0) {
        PyErr_SetString(PyExc_ValueError, "line numbers start at 0 or 1");
        return NULL;
    }
    Py_ssize_t n;
    const char *p = chunk_text(text, &n);
    if (p == NULL)
        return NULL;
    Chunk *it = PyObject_New(Chunk, &ChunkType);
    if (it == NULL)
        return NULL;
    it->formatter = (Formatter *)Py_NewRef(self);
    it->text = Py_NewRef(text);
    it->line = p;
    it->end = p + n;
    it->number = first;
    counter_set(&it->digits, (uint64_t)first);
    it->pending = -1;
    return (PyObject *)it;
}

PyDoc_STRVAR(body_doc,
             "body(can_id, extended, data) -> str | None\n\n"
             "The text after \" :: \" of a data frame (text style), or None when this formatter leaves the "
             "frame to cantools (unknown or undescribed message, wrong length, bad CRC).");

static PyObject *Formatter_body(Formatter *self, PyObject *args) {
    unsigned long id;
    int extended;
    Py_buffer data;
    if (!PyArg_ParseTuple(args, "kpy*", &id, &extended, &data))
        return NULL;
    msg_t *m = self->json || id > CAN_EFF_MASK ? NULL : find(self, (uint32_t)id, extended);
    char hex[16];
    uint64_t le = 0, be = 0;
    int ok = m != NULL && m->kind == HANDLED && data.len == m->length;
    for (Py_ssize_t i = 0; ok && i < data.len; i++) {
        static const char digits[] = "0123456789ABCDEF";
        hex[2 * i] = digits[((const uint8_t *)data.buf)[i] >> 4];
        hex[2 * i + 1] = digits[((const uint8_t *)data.buf)[i] & 15];
    }
    PyBuffer_Release(&data);
    if (!ok || read_payload(self, m, hex, 2 * m->length, &le, &be) < 0)
        Py_RETURN_NONE;
    buf_t b = {0};
    PyObject *out = NULL;
    if (reserve(&b, self->max_line + SLACK) == 0) {
        put_padded(&b, m->open, m->open_n);
        if (put_signals(self, &b, m, le, be) == 0) {
            PUT_LITERAL(&b, ")");
            out = to_str(self, &b);
        }
    }
    discard(&b);
    return out;
}

PyDoc_STRVAR(take_refused_doc,
             "take_refused() -> list[tuple[int, int]]\n\n"
             "(index in `messages`, frames) for each refused message whose frames were written since the last "
             "call; their counts start again from 0.");

static PyObject *Formatter_take_refused(Formatter *self, PyObject *Py_UNUSED(ignored)) {
    PyObject *out = PyList_New(0);
    for (Py_ssize_t i = 0; out != NULL && i < self->nmsgs; i++) {
        msg_t *m = &self->msgs[i];
        if (!m->refused)
            continue;
        PyObject *item = Py_BuildValue("(nL)", i, m->refused);
        if (item == NULL || PyList_Append(out, item) < 0)
            Py_CLEAR(out);
        Py_XDECREF(item);
        m->refused = 0;
    }
    return out;
}

static PyMethodDef Formatter_methods[] = {
    {"chunk", (PyCFunction)Formatter_chunk, METH_VARARGS, chunk_doc},
    {"take_refused", (PyCFunction)Formatter_take_refused, METH_NOARGS, take_refused_doc},
    {"body", (PyCFunction)Formatter_body, METH_VARARGS, body_doc},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef Formatter_members[] = {
    {"ascii", T_INT, offsetof(Formatter, ascii), READONLY, "true when every output is ASCII"},
    {"decoded", T_LONGLONG, offsetof(Formatter, decoded), 0, "frames of known messages formatted"},
    {"unknown", T_LONGLONG, offsetof(Formatter, unknown), 0, "frames of unknown identifiers formatted"},
    {NULL, 0, 0, 0, NULL},
};

PyDoc_STRVAR(Formatter_doc,
             "Formatter(messages, crc_table, json, channel=None)\n\n"
             "Decodes the plain lines of candump text into output lines. `messages`: one tuple per message of "
             "the DBC, (id, extended, kind (0 checked path, 1 decoded here, 2 refused: the text of cantools' "
             "error), length, crc_start or -1, open, mid, signals), a signal (big_endian, "
             "shift, length, signed, kind (0 raw, 1 int scaling, 2 float), scale, offset, prefix (with the "
             "separator after the signal before), unit, "
             "labels by raw value); frames of messages of kind 0 take the checked path. See "
             "canhil.trace.decode.");

static PyTypeObject FormatterType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "canhil._tracecore.Formatter",
    .tp_basicsize = sizeof(Formatter),
    .tp_dealloc = (destructor)Formatter_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = Formatter_doc,
    .tp_methods = Formatter_methods,
    .tp_members = Formatter_members,
    .tp_init = (initproc)Formatter_init,
    .tp_new = PyType_GenericNew,
};

/* ---------------------------------------------------------------------------------------------------------
 * plain_frames: LogFrame tuples for the review
 */

PyDoc_STRVAR(plain_frames_doc,
             "plain_frames(text, first, frame_type) -> list\n\n"
             "The lines of a chunk of candump text whose first line is number `first`: a `frame_type` "
             "(canhil.bus.candump.LogFrame) for each plain data frame line with an identifier in range and at "
             "most 8 data bytes, else the line's number (the checked parser reads it).");

static PyObject *plain_frames(PyObject *module, PyObject *args) {
    PyObject *text;
    PyTypeObject *type;
    long long first;
    if (!PyArg_ParseTuple(args, "ULO!", &text, &first, &PyType_Type, &type))
        return NULL;
    if (!PyType_IsSubtype(type, &PyTuple_Type)) {
        PyErr_SetString(PyExc_TypeError, "frame_type must be a tuple type");
        return NULL;
    }
    Py_ssize_t n;
    const char *p = chunk_text(text, &n);
    if (p == NULL)
        return NULL;
    const char *end = p + n;
    PyObject *out = PyList_New(0), *channel = NULL;
    if (out == NULL)
        return NULL;
    long long number = first;
    plain_t f;
    for (const char *line = p; line < end; number++) {
        const char *nl = memchr(line, '\n', (size_t)(end - line));
        PyObject *item = NULL;
        if (nl != NULL && scan_plain(line, nl, 0, NULL, 0, &f) && f.hex_n <= 16 && !(f.hex_n & 1)) {
            uint32_t id = ident_value(&f);
            int extended = f.ident_n == 8;
            if (id <= (extended ? CAN_EFF_MASK : CAN_SFF_MASK)) {
                uint8_t data[8];
                for (Py_ssize_t i = 0; i < f.hex_n / 2; i++)
                    data[i] = (uint8_t)(hex_value(f.hex[2 * i]) << 4 | hex_value(f.hex[2 * i + 1]));
                double t;
                if (seconds(line + 1, f.chan - 2, &t) < 0)
                    goto next; /* many digits of fraction: the checked parser reads them */
                if (channel == NULL || PyUnicode_GET_LENGTH(channel) != f.chan_n ||
                    memcmp(PyUnicode_DATA(channel), f.chan, (size_t)f.chan_n) != 0) {
                    Py_XDECREF(channel);
                    channel = PyUnicode_DecodeASCII(f.chan, f.chan_n, "strict");
                    if (channel == NULL)
                        goto fail;
                }
                item = type->tp_alloc(type, 11);
                if (item == NULL)
                    goto fail;
                PyObject *fields[11] = {PyLong_FromLongLong(number), PyFloat_FromDouble(t), Py_NewRef(channel),
                                        PyLong_FromUnsignedLong(id), PyBool_FromLong(extended),
                                        PyBytes_FromStringAndSize((const char *)data, f.hex_n / 2),
                                        Py_NewRef(Py_False), Py_NewRef(Py_False), Py_NewRef(Py_None),
                                        Py_NewRef(Py_None), Py_NewRef(Py_None)};
                int bad = 0;
                for (int i = 0; i < 11; i++) {
                    bad |= fields[i] == NULL;
                    PyTuple_SET_ITEM(item, i, fields[i]);
                }
                if (bad) {
                    Py_DECREF(item);
                    goto fail;
                }
            }
        }
    next:
        if (item == NULL && (item = PyLong_FromLongLong(number)) == NULL)
            goto fail;
        int rc = PyList_Append(out, item);
        Py_DECREF(item);
        if (rc < 0)
            goto fail;
        line = nl != NULL ? nl + 1 : end;
    }
    Py_XDECREF(channel);
    return out;
fail:
    Py_XDECREF(channel);
    Py_DECREF(out);
    return NULL;
}

static PyMethodDef tracecore_methods[] = {
    {"plain_frames", plain_frames, METH_VARARGS, plain_frames_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef tracecore_module = {
    PyModuleDef_HEAD_INIT, "canhil._tracecore",
    "The per-line loop of reading and decoding candump logs (see the source's header).", -1, tracecore_methods,
};

PyMODINIT_FUNC PyInit__tracecore(void) {
    if (PyType_Ready(&FormatterType) < 0 || PyType_Ready(&ChunkType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&tracecore_module);
    if (m == NULL)
        return NULL;
    if (PyModule_AddObjectRef(m, "Formatter", (PyObject *)&FormatterType) < 0 ||
        PyModule_AddStringConstant(m, "SOURCE_SHA256", SOURCE_SHA256) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
