/*
 * lcc.c: a lateral controller (LCC) for canhil's vehicle ECU, on raw SocketCAN, written from docs/protocol.md
 * alone: no canhil code, no Python.
 *
 * It answers every valid VDM_Sensors frame with one LCC_Command: a PI law on the yaw-rate error against the
 * reference r_d of the paper's eq. (50), clamped to the axle force limit, then the inner force loop of eq. (49)
 * on FyfActual from VDM_Chassis, which gives the road-wheel angle it commands. Both received messages are
 * checked as AUTOSAR E2E Profile 1 (length, CRC, alive counter, the receiver state machine); data older than
 * 30 ms are not used, and then it says FALLBACK (INIT before the first valid data) every 10 ms instead.
 *
 *   build:  cc -std=c11 -O2 -Wall -Wextra -o lcc lcc.c -lm        (or: make)
 *   run:    ./lcc [-i IFACE] [-s TIME_SCALE] [-n COMMANDS]          IFACE vcan0 by default; stops on SIGINT/SIGTERM
 *           ./lcc --offline < frames.log                            candump -L lines in, its commands out
 *           ./lcc --selftest                                        CRC check values, the document's examples
 *           ./lcc --crc DATA_ID HEX                                 the Profile 1 CRC of an 8-byte payload
 *
 * TIME_SCALE is canhil vehicle's --time-scale: its emulated time runs that many times slower than the wall
 * clock, and the timeouts here are in emulated time. At exit it prints one JSON line: the commands it sent by
 * CtrlStatus and what its receivers rejected, by message and kind.
 */
#define _DEFAULT_SOURCE
#include <errno.h>
#include <math.h>
#include <net/if.h>
#include <poll.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <linux/can.h>
#include <linux/can/raw.h>

/* -- the protocol (docs/protocol.md) --------------------------------------------------------------------------- */
#define SENSORS_ID 0x1A0
#define COMMAND_ID 0x1A1
#define CHASSIS_ID 0x1A2
#define SENSORS_DATA_ID 2833
#define COMMAND_DATA_ID 3105
#define CHASSIS_DATA_ID 2834
#define PERIOD_S 0.010       /* of every control message */
#define DATA_TIMEOUT_S 0.030 /* older data are not used: FALLBACK */

enum ctrl_status { INIT = 0, ACTIVE = 1, SATURATED = 2, FALLBACK = 3, FAULT = 4 };
static const char *const CTRL_NAME[] = {"INIT", "ACTIVE", "SATURATED", "FALLBACK", "FAULT"};

/* -- the law: the paper's H-infinity SOF gains and the eq. (49) force loop (docs/protocol.md, "Numbers") -------- */
#define WHEELBASE_M 2.7
#define KUS 0.002          /* s^2/m^2 */
#define U_MAX_N 1125.0     /* |Fyf| limit */
#define K_R (-25945.0)     /* N per rad/s of r - r_d */
#define K_I (-4356.0)      /* N per rad of its integral */
#define CF_N_RAD 36261.0   /* front cornering stiffness */
#define P1 (0.1 / CF_N_RAD)
#define P2 (12.0 / CF_N_RAD)
#define DELTA_MAX_RAD 0.35 /* road-wheel angle limit */

/* -- CRC-8, polynomial 0x1D, most significant bit first, no final XOR -------------------------------------------- */
static uint8_t crc8(const uint8_t *data, size_t n, uint8_t crc)
{
    for (size_t i = 0; i < n; i++) {
        crc ^= data[i];
        for (int bit = 0; bit < 8; bit++)
            crc = (uint8_t)((crc & 0x80) ? (crc << 1) ^ 0x1D : crc << 1);
    }
    return crc;
}

/* E2E Profile 1, Data ID mode "both": Data ID low byte, high byte, then payload bytes 1..7 */
static uint8_t p1_crc(uint16_t data_id, const uint8_t payload[8])
{
    const uint8_t id[2] = {(uint8_t)(data_id & 0xFF), (uint8_t)(data_id >> 8)};
    return crc8(payload + 1, 7, crc8(id, 2, 0x00));
}

/* -- signals: little-endian bit fields of the payload read as one 64-bit integer ----------------------------------- */
static uint64_t le64(const uint8_t d[8])
{
    uint64_t v = 0;
    for (int i = 7; i >= 0; i--)
        v = v << 8 | d[i];
    return v;
}

static int64_t field(uint64_t payload, int start, int length, int is_signed)
{
    uint64_t raw = (payload >> start) & ((UINT64_C(1) << length) - 1);
    if (is_signed && (raw >> (length - 1)))
        return (int64_t)raw - (INT64_C(1) << length);
    return (int64_t)raw;
}

/* the raw value of a physical one, saturated to the signal's range */
static uint64_t put(double physical, double scale, int start, int length, int is_signed)
{
    int64_t lo = is_signed ? -(INT64_C(1) << (length - 1)) : 0;
    int64_t hi = is_signed ? (INT64_C(1) << (length - 1)) - 1 : (INT64_C(1) << length) - 1;
    double r = round(physical / scale);
    int64_t raw = r < (double)lo ? lo : r > (double)hi ? hi : (int64_t)r;
    return ((uint64_t)raw & ((UINT64_C(1) << length) - 1)) << start;
}

static void encode_command(uint8_t out[8], int counter, int status, int echo, double fyf, double delta)
{
    uint64_t v = (uint64_t)(counter & 0xF) << 8 | (uint64_t)(status & 0xF) << 12 | (uint64_t)(echo & 0xFF) << 16;
    v |= put(fyf, 0.1, 24, 18, 1) | put(delta, 1e-5, 42, 17, 1);
    for (int i = 0; i < 8; i++)
        out[i] = (uint8_t)(v >> (8 * i));
    out[0] = p1_crc(COMMAND_DATA_ID, out);
}

/* -- the E2E Profile 1 receiver ------------------------------------------------------------------------------------ */
enum e2e_status { OK, OK_SOME_LOST, INITIAL, REPEATED, WRONG_SEQUENCE, WRONG_CRC, WRONG_LENGTH, NO_NEW_DATA, N_STATUS };
static const char *const STATUS_NAME[] = {"OK", "OK_SOME_LOST", "INITIAL", "REPEATED", "WRONG_SEQUENCE",
                                          "WRONG_CRC", "WRONG_LENGTH", "NO_NEW_DATA"};
enum e2e_state { NODATA, STATE_INIT, VALID, INVALID };
#define WINDOW 4
#define MIN_OK 2
#define MAX_ERRORS_VALID 1
#define MAX_DELTA 2

struct receiver {
    const char *name;
    uint16_t data_id;
    int last_counter; /* -1: no sequence yet */
    enum e2e_state state;
    enum e2e_status window[WINDOW];
    int filled, next;
    double last_usable_s;
    long counts[N_STATUS];
};

static int usable(enum e2e_status s) { return s == OK || s == OK_SOME_LOST || s == INITIAL; }
static int is_error(enum e2e_status s) { return s == WRONG_SEQUENCE || s == WRONG_CRC || s == WRONG_LENGTH; }

static enum e2e_status profile_check(struct receiver *rx, const uint8_t *data, int length)
{
    if (length != 8)
        return WRONG_LENGTH;
    if (data[0] != p1_crc(rx->data_id, data))
        return WRONG_CRC;
    int counter = data[1] & 0x0F;
    if (counter > 14)
        return WRONG_SEQUENCE;
    int previous = rx->last_counter;
    rx->last_counter = counter;
    if (previous < 0)
        return INITIAL;
    int delta = (counter - previous + 15) % 15;
    return delta == 0 ? REPEATED : delta == 1 ? OK : delta <= MAX_DELTA ? OK_SOME_LOST : WRONG_SEQUENCE;
}

/* check one frame; true when its data may be used (the state machine is VALID and the frame is new and intact) */
static int receive(struct receiver *rx, const uint8_t *data, int length, double now)
{
    enum e2e_status s = profile_check(rx, data, length);
    rx->counts[s]++;
    if (usable(s))
        rx->last_usable_s = now;
    if (s == REPEATED)
        return 0; /* not new data: the window does not move */
    if (rx->state == NODATA) {
        if (is_error(s))
            return 0;
        rx->state = STATE_INIT;
    }
    rx->window[rx->next] = s;
    rx->next = (rx->next + 1) % WINDOW;
    if (rx->filled < WINDOW)
        rx->filled++;
    int oks = 0, errors = 0;
    for (int i = 0; i < rx->filled; i++) {
        oks += usable(rx->window[i]);
        errors += is_error(rx->window[i]);
    }
    if (rx->state == VALID) {
        if (errors > MAX_ERRORS_VALID)
            rx->state = INVALID;
    } else if (errors == 0 && oks >= MIN_OK) {
        rx->state = VALID;
    } else if (rx->state == STATE_INIT && errors > 0) {
        rx->state = INVALID;
    }
    return rx->state == VALID && usable(s);
}

/* nothing usable for longer than the timeout: the next frame starts a new sequence */
static int timed_out(struct receiver *rx, double now)
{
    if (now - rx->last_usable_s <= DATA_TIMEOUT_S)
        return 0;
    if (rx->last_counter >= 0 || rx->filled) {
        rx->counts[NO_NEW_DATA]++;
        rx->last_counter = -1;
        rx->filled = rx->next = 0;
        if (rx->state != NODATA)
            rx->state = INVALID;
    }
    return 1;
}

/* -- the controller -------------------------------------------------------------------------------------------------- */
struct controller {
    struct receiver sensors, chassis;
    int have_sensors, have_chassis;
    double sensors_at, chassis_at; /* when their data arrived (emulated s) */
    int sample_time, last_sample;  /* SampleTime of the newest valid sample, of the one the law last ran on (-1) */
    double yaw, steer_req, speed, fyf_actual;
    double int_r, int_f; /* the integrals of the yaw-rate error and of the force error */
    enum ctrl_status status;
    int counter; /* LCC_Command's alive counter */
    double last_idle_send;
    long sent[5];
};

static void controller_init(struct controller *c)
{
    memset(c, 0, sizeof *c);
    c->sensors = (struct receiver){.name = "VDM_Sensors", .data_id = SENSORS_DATA_ID, .last_counter = -1};
    c->chassis = (struct receiver){.name = "VDM_Chassis", .data_id = CHASSIS_DATA_ID, .last_counter = -1};
    c->last_sample = -1;
    c->status = INIT;
    c->last_idle_send = -1e9;
}

static double clamp(double v, double limit) { return v > limit ? limit : v < -limit ? -limit : v; }

static void send_command(struct controller *c, uint8_t out[8], double fyf, double delta)
{
    encode_command(out, c->counter, c->status, c->sample_time, fyf, delta);
    c->counter = (c->counter + 1) % 15;
    c->sent[c->status]++;
}

/* one step of the law on the newest sample; writes the command into out */
static void compute(struct controller *c, double now, uint8_t out[8])
{
    double dt = PERIOD_S;
    if (c->last_sample >= 0) { /* the exact sampling interval, from SampleTime (wraps at 256 ms) */
        int step_ms = (c->sample_time - c->last_sample + 256) % 256;
        if (step_ms > 0 && step_ms <= 1000 * DATA_TIMEOUT_S)
            dt = step_ms / 1000.0;
    }
    c->last_sample = c->sample_time;
    double vx = c->speed > 1.0 ? c->speed : 1.0;
    double r_d = vx * c->steer_req / (WHEELBASE_M * (1.0 + KUS * vx * vx)); /* eq. (50) */
    double e = c->yaw - r_d;
    double held = K_R * e + K_I * c->int_r;
    if (fabs(held) < U_MAX_N || K_I * e * held < 0)
        c->int_r += e * dt; /* conditional integration: held while saturated and winding further */
    double u = K_R * e + K_I * c->int_r;
    double fyf = clamp(u, U_MAX_N);
    double delta;
    if (c->have_chassis && now - c->chassis_at <= DATA_TIMEOUT_S && c->chassis.state == VALID) {
        double ef = fyf - c->fyf_actual; /* eq. (49) */
        double held_d = P1 * ef + P2 * c->int_f;
        if (fabs(held_d) < DELTA_MAX_RAD || ef * held_d < 0)
            c->int_f += ef * dt;
        delta = clamp(P1 * ef + P2 * c->int_f, DELTA_MAX_RAD);
    } else {
        delta = clamp(P2 * c->int_f, DELTA_MAX_RAD); /* no force measurement: the integral held */
    }
    c->status = fyf != u ? SATURATED : ACTIVE;
    send_command(c, out, fyf, delta);
}

/* a received frame; returns 1 when it produced a command in out */
static int on_frame(struct controller *c, uint32_t id, const uint8_t *data, int length, double now, uint8_t out[8])
{
    if (id == SENSORS_ID) {
        if (!receive(&c->sensors, data, length, now))
            return 0;
        uint64_t v = le64(data);
        c->sample_time = (int)field(v, 12, 8, 0);
        c->yaw = field(v, 20, 15, 1) * 1e-4;
        c->steer_req = field(v, 35, 12, 1) * 1e-4;
        c->speed = field(v, 55, 9, 0) * 0.125;
        c->have_sensors = 1;
        c->sensors_at = now;
        compute(c, now, out);
        return 1;
    }
    if (id == CHASSIS_ID && receive(&c->chassis, data, length, now)) {
        c->fyf_actual = field(le64(data), 12, 18, 1) * 0.1;
        c->have_chassis = 1;
        c->chassis_at = now;
    }
    return 0;
}

/* the time passes: while no fresh sensor data, say so every period (FALLBACK, or INIT before any); 1 if it did */
static int on_time(struct controller *c, double now, uint8_t out[8])
{
    timed_out(&c->chassis, now);
    int stale = timed_out(&c->sensors, now) || !c->have_sensors || now - c->sensors_at > DATA_TIMEOUT_S;
    if (!stale || now - c->last_idle_send < PERIOD_S)
        return 0;
    if (c->status != INIT && c->status != FALLBACK) {
        c->int_r = c->int_f = 0.0; /* the law starts afresh when data come back */
        c->last_sample = -1;
    }
    c->status = c->status == INIT ? INIT : FALLBACK;
    c->last_idle_send = now;
    send_command(c, out, 0.0, 0.0);
    return 1;
}

static void print_summary(const struct controller *c)
{
    printf("{\"commands\": {");
    for (int s = 0; s < 5; s++)
        printf("%s\"%s\": %ld", s ? ", " : "", CTRL_NAME[s], c->sent[s]);
    long frames = 0;
    for (int s = OK; s < NO_NEW_DATA; s++)
        frames += c->sensors.counts[s];
    printf("}, \"sensor_frames\": %ld, \"rejected\": {", frames);
    const struct receiver *rx[2] = {&c->sensors, &c->chassis};
    for (int r = 0; r < 2; r++) {
        printf("%s\"%s\": {", r ? ", " : "", rx[r]->name);
        int first = 1;
        for (int s = REPEATED; s < N_STATUS; s++) {
            if (rx[r]->counts[s]) {
                printf("%s\"%s\": %ld", first ? "" : ", ", STATUS_NAME[s], rx[r]->counts[s]);
                first = 0;
            }
        }
        if (rx[r]->counts[OK_SOME_LOST])
            printf("%s\"OK_SOME_LOST\": %ld", first ? "" : ", ", rx[r]->counts[OK_SOME_LOST]);
        printf("}");
    }
    printf("}}\n");
    fflush(stdout);
}

/* -- the modes --------------------------------------------------------------------------------------------------- */
static volatile sig_atomic_t stop;
static void on_signal(int sig) { (void)sig; stop = 1; }

static double monotonic_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int run_socket(const char *iface, double time_scale, long max_commands)
{
    int fd = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (fd < 0) {
        fprintf(stderr, "lcc: error: cannot open a CAN socket: %s\n", strerror(errno));
        return 1;
    }
    struct ifreq ifr;
    memset(&ifr, 0, sizeof ifr);
    snprintf(ifr.ifr_name, sizeof ifr.ifr_name, "%s", iface);
    if (ioctl(fd, SIOCGIFINDEX, &ifr) < 0) {
        fprintf(stderr, "lcc: error: no CAN interface %s: %s\n", iface, strerror(errno));
        return 1;
    }
    /* only the two VDM messages: 11-bit data frames with these identifiers */
    struct can_filter filters[2] = {{SENSORS_ID, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG},
                                    {CHASSIS_ID, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG}};
    setsockopt(fd, SOL_CAN_RAW, CAN_RAW_FILTER, filters, sizeof filters);
    struct sockaddr_can addr = {.can_family = AF_CAN, .can_ifindex = ifr.ifr_ifindex};
    if (bind(fd, (struct sockaddr *)&addr, sizeof addr) < 0) {
        fprintf(stderr, "lcc: error: cannot bind to %s: %s\n", iface, strerror(errno));
        return 1;
    }
    struct sigaction sa = {.sa_handler = on_signal};
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    struct controller c;
    controller_init(&c);
    double t0 = monotonic_s();
    long commands = 0;
    uint8_t out[8];
    while (!stop && (max_commands <= 0 || commands < max_commands)) {
        struct pollfd p = {.fd = fd, .events = POLLIN};
        int ready = poll(&p, 1, (int)(PERIOD_S * time_scale * 1000 / 2) + 1);
        double now = (monotonic_s() - t0) / time_scale; /* the vehicle's emulated seconds */
        int have = 0;
        if (ready > 0) {
            struct can_frame frame;
            ssize_t n = read(fd, &frame, sizeof frame);
            if (n == (ssize_t)sizeof frame)
                have = on_frame(&c, frame.can_id & CAN_SFF_MASK, frame.data, frame.can_dlc, now, out);
        } else if (ready < 0 && errno != EINTR) {
            fprintf(stderr, "lcc: error: poll: %s\n", strerror(errno));
            break;
        }
        if (!have)
            have = on_time(&c, now, out);
        if (have) {
            struct can_frame cmd = {.can_id = COMMAND_ID, .can_dlc = 8};
            memcpy(cmd.data, out, 8);
            if (write(fd, &cmd, sizeof cmd) != (ssize_t)sizeof cmd && errno != ENOBUFS) {
                fprintf(stderr, "lcc: error: send on %s: %s\n", iface, strerror(errno));
                break;
            }
            commands++;
        }
    }
    close(fd);
    print_summary(&c);
    return 0;
}

/* candump -L lines on stdin ("(1.000000) vcan0 1A0#D985471F40860778"), each frame at its timestamp in emulated
 * seconds; the commands it would send on stdout, at the same instants. Lines that are not frames are skipped. */
static int run_offline(void)
{
    struct controller c;
    controller_init(&c);
    char line[256];
    uint8_t out[8];
    while (fgets(line, sizeof line, stdin)) {
        double t;
        char iface[32], text[64];
        if (sscanf(line, " (%lf) %31s %63s", &t, iface, text) != 3)
            continue;
        char *hash = strchr(text, '#');
        if (!hash || hash[1] == '#' || hash[1] == 'R')
            continue; /* not a classical data frame */
        *hash = '\0';
        const char *hex = hash + 1;
        size_t digits = strlen(hex);
        if (strlen(text) != 3 || digits % 2 || digits > 16)
            continue; /* an extended identifier, or not a classical frame in plain candump syntax */
        uint32_t id = (uint32_t)strtoul(text, NULL, 16);
        uint8_t data[8];
        int length = (int)digits / 2;
        for (int i = 0; i < length; i++) {
            unsigned byte;
            sscanf(hex + 2 * i, "%2x", &byte);
            data[i] = (uint8_t)byte;
        }
        if (on_time(&c, t, out))
            printf("(%.6f) lcc %03X#%02X%02X%02X%02X%02X%02X%02X%02X\n", t, COMMAND_ID, out[0], out[1], out[2],
                   out[3], out[4], out[5], out[6], out[7]);
        if (on_frame(&c, id, data, length, t, out))
            printf("(%.6f) lcc %03X#%02X%02X%02X%02X%02X%02X%02X%02X\n", t, COMMAND_ID, out[0], out[1], out[2],
                   out[3], out[4], out[5], out[6], out[7]);
    }
    fflush(stdout);
    print_summary(&c);
    return 0;
}

static int parse_hex8(const char *hex, uint8_t out[8])
{
    if (strlen(hex) != 16)
        return 0;
    for (int i = 0; i < 8; i++) {
        unsigned byte;
        if (sscanf(hex + 2 * i, "%2x", &byte) != 1)
            return 0;
        out[i] = (uint8_t)byte;
    }
    return 1;
}

static int selftest(void)
{
    int failed = 0;
    const uint8_t check[] = "123456789";
#define EXPECT(cond, what)                                                                                             \
    do {                                                                                                               \
        if (!(cond)) {                                                                                                 \
            fprintf(stderr, "selftest: FAILED: %s\n", what);                                                           \
            failed = 1;                                                                                                \
        }                                                                                                              \
    } while (0)
    EXPECT(crc8(check, 9, 0x00) == 0x37, "CRC of \"123456789\", start 0x00, no final XOR, is 0x37");
    unsigned j1850 = crc8(check, 9, 0xFF) ^ 0xFFu; /* the standard's start value and final XOR */
    EXPECT(j1850 == 0x4Bu, "CRC-8/SAE-J1850 check value 0x4B");
    /* the worked examples of docs/protocol.md */
    uint8_t sensors[8];
    parse_hex8("D985471F40860778", sensors);
    uint64_t v = le64(sensors);
    EXPECT(p1_crc(SENSORS_DATA_ID, sensors) == 0xD9, "VDM_Sensors example: CRC 0xD9");
    EXPECT((sensors[1] & 0x0F) == 5 && field(v, 12, 8, 0) == 120, "VDM_Sensors example: counter 5, SampleTime 120");
    EXPECT(field(v, 20, 15, 1) == 500 && field(v, 35, 12, 1) == 200, "VDM_Sensors example: YawRate, SteerWheelReq");
    EXPECT(field(v, 47, 8, 1) == 15 && field(v, 55, 9, 0) == 240, "VDM_Sensors example: LatAccel, VehSpeed");
    uint8_t command[8], expected[8];
    encode_command(command, 7, ACTIVE, 120, -350.5, 0.01234);
    parse_hex8("2117784FF24B1300", expected);
    EXPECT(memcmp(command, expected, 8) == 0, "LCC_Command example: 21 17 78 4F F2 4B 13 00");
    /* a negative field and the receiver's rules */
    struct receiver rx = {.name = "test", .data_id = SENSORS_DATA_ID, .last_counter = -1};
    uint8_t frame[8];
    memcpy(frame, sensors, 8);
    int used[6];
    for (int i = 0; i < 6; i++) { /* counters 5, 6, 6 (repeated), 8 (one lost), 12 (wrong sequence), 13 */
        static const int counters[6] = {5, 6, 6, 8, 12, 13};
        frame[1] = (uint8_t)((frame[1] & 0xF0) | counters[i]);
        frame[0] = p1_crc(SENSORS_DATA_ID, frame);
        used[i] = receive(&rx, frame, 8, 0.0);
    }
    EXPECT(!used[0] && used[1] && !used[2] && used[3] && !used[4] && used[5], "receiver: counter rules");
    EXPECT(rx.counts[REPEATED] == 1 && rx.counts[OK_SOME_LOST] == 1 && rx.counts[WRONG_SEQUENCE] == 1,
           "receiver: counts by kind");
    frame[0] ^= 0x01;
    EXPECT(!receive(&rx, frame, 8, 0.0) && rx.counts[WRONG_CRC] == 1, "receiver: a wrong CRC is rejected");
    EXPECT(!receive(&rx, frame, 7, 0.0) && rx.counts[WRONG_LENGTH] == 1, "receiver: a short frame is rejected");
    if (!failed)
        printf("selftest: ok\n");
    return failed;
}

static void usage(void)
{
    fprintf(stderr, "usage: lcc [-i IFACE] [-s TIME_SCALE] [-n COMMANDS] | --offline | --selftest | "
                    "--crc DATA_ID HEX16\n");
}

int main(int argc, char **argv)
{
    const char *iface = "vcan0";
    double time_scale = 1.0;
    long max_commands = 0;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (!strcmp(a, "--selftest"))
            return selftest();
        if (!strcmp(a, "--offline"))
            return run_offline();
        if (!strcmp(a, "--crc") && i + 2 < argc) {
            uint8_t payload[8];
            char *end;
            long id = strtol(argv[i + 1], &end, 0);
            if (*end || id < 0 || id > 0xFFFF || !parse_hex8(argv[i + 2], payload)) {
                fprintf(stderr, "lcc: error: --crc needs a Data ID 0..65535 and 16 hex digits\n");
                return 2;
            }
            printf("%02X\n", p1_crc((uint16_t)id, payload));
            return 0;
        }
        if (!strcmp(a, "-i") && i + 1 < argc) {
            iface = argv[++i];
        } else if (!strcmp(a, "-s") && i + 1 < argc) {
            char *end;
            time_scale = strtod(argv[++i], &end);
            if (*end || !(time_scale > 0) || !isfinite(time_scale)) {
                fprintf(stderr, "lcc: error: -s needs a positive time scale, got %s\n", argv[i]);
                return 2;
            }
        } else if (!strcmp(a, "-n") && i + 1 < argc) {
            max_commands = strtol(argv[++i], NULL, 10);
        } else {
            usage();
            return 2;
        }
    }
    return run_socket(iface, time_scale, max_commands);
}
