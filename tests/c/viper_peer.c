/* A controller peer of viper's lockstep wire protocol, version 1, in plain C (POSIX sockets).
 *
 * It shows the protocol from outside Python (docs/wire-protocol.md): listen on a Unix socket,
 * read HELLO, answer WELCOME, then answer every STEP with a COMMAND carrying the same seq,
 * until BYE. Its law is a pitch loop on the elevator around the first command it is given
 * (the trim): elevator = e0 + KA (alpha - ref_alpha) + KQ q; the other inputs hold.
 * Flags make it misbehave on purpose, for the tests:
 *
 *   viper_peer SOCKET_PATH [--die-at K] [--sleep-at K --sleep-ms MS] [--garbage-at K]
 *                          [--version V]
 *
 * Build: gcc -std=c11 -O2 -ffp-contract=off -o viper_peer viper_peer.c
 * (no fused multiply-add, so the law's arithmetic is Python's to the bit).
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <time.h>
#include <unistd.h>

enum { HELLO = 1, WELCOME = 2, STEP = 3, COMMAND = 4, BYE = 5, ERROR = 6 };
#define KA 0.5
#define KQ 0.2
#define MAX_PAYLOAD (1 << 20)

/* The 16-byte header, little-endian (this peer assumes a little-endian host). */
struct header { char magic[4]; uint16_t version; uint16_t type; uint32_t seq; uint32_t length; };

static int read_all(int fd, void *buf, size_t n) {
    char *p = buf;
    while (n > 0) {
        ssize_t got = read(fd, p, n);
        if (got <= 0) return -1;
        p += got; n -= (size_t)got;
    }
    return 0;
}

static int write_all(int fd, const void *buf, size_t n) {
    const char *p = buf;
    while (n > 0) {
        ssize_t put = write(fd, p, n);
        if (put <= 0) return -1;
        p += put; n -= (size_t)put;
    }
    return 0;
}

static int send_msg(int fd, uint16_t version, uint16_t type, uint32_t seq, const void *payload,
                    uint32_t length) {
    struct header h = {{'V', 'I', 'P', 'R'}, version, type, seq, length};
    if (write_all(fd, &h, sizeof h) < 0) return -1;
    return length ? write_all(fd, payload, length) : 0;
}

int main(int argc, char **argv) {
    if (argc < 2) { fprintf(stderr, "usage: viper_peer SOCKET_PATH [flags]\n"); return 2; }
    long die_at = -1, sleep_at = -1, sleep_ms = 0, garbage_at = -1, version = 1;
    for (int i = 2; i + 1 < argc; i += 2) {
        long v = atol(argv[i + 1]);
        if (!strcmp(argv[i], "--die-at")) die_at = v;
        else if (!strcmp(argv[i], "--sleep-at")) sleep_at = v;
        else if (!strcmp(argv[i], "--sleep-ms")) sleep_ms = v;
        else if (!strcmp(argv[i], "--garbage-at")) garbage_at = v;
        else if (!strcmp(argv[i], "--version")) version = v;
        else { fprintf(stderr, "viper_peer: unknown flag %s\n", argv[i]); return 2; }
    }
    signal(SIGPIPE, SIG_IGN);
    int lfd = socket(AF_UNIX, SOCK_STREAM, 0);
    struct sockaddr_un addr = {.sun_family = AF_UNIX};
    strncpy(addr.sun_path, argv[1], sizeof addr.sun_path - 1);
    unlink(argv[1]);
    if (bind(lfd, (struct sockaddr *)&addr, sizeof addr) < 0 || listen(lfd, 1) < 0) {
        perror("viper_peer: listen"); return 1;
    }
    int fd = accept(lfd, NULL, NULL);
    if (fd < 0) { perror("viper_peer: accept"); return 1; }

    static char payload[MAX_PAYLOAD];
    struct header h;
    /* HELLO: u16 n_x, n_u, n_ref, reserved; f64 period_s; u32 names_len; names (NUL-ended:
     * states, inputs, refs); JSON (ignored here). */
    if (read_all(fd, &h, sizeof h) < 0 || memcmp(h.magic, "VIPR", 4) || h.type != HELLO ||
        h.length > MAX_PAYLOAD || read_all(fd, payload, h.length) < 0) {
        fprintf(stderr, "viper_peer: no HELLO\n"); return 1;
    }
    if (h.version != 1) {
        const char *why = "this peer speaks protocol version 1";
        send_msg(fd, 1, ERROR, 0, why, (uint32_t)strlen(why));
        return 1;
    }
    uint16_t sizes[4];
    memcpy(sizes, payload, sizeof sizes);
    int n_x = sizes[0], n_u = sizes[1], n_ref = sizes[2];
    uint32_t names_len;
    memcpy(&names_len, payload + 16, 4);
    /* The indices this law needs, found by name. */
    int i_alpha = -1, i_q = -1, i_elev = -1, r_alpha = -1;
    const char *name = payload + 20;
    for (int k = 0; k < n_x + n_u + n_ref; k++) {
        if (k < n_x && !strcmp(name, "alpha")) i_alpha = k;
        if (k < n_x && !strcmp(name, "q")) i_q = k;
        if (k >= n_x && k < n_x + n_u && !strcmp(name, "elevator")) i_elev = k - n_x;
        if (k >= n_x + n_u && !strcmp(name, "alpha")) r_alpha = k - n_x - n_u;
        name += strlen(name) + 1;
    }
    if (i_alpha < 0 || i_q < 0 || i_elev < 0 || r_alpha < 0) {
        const char *why = "viper_peer needs the states alpha and q, the input elevator and an "
                          "alpha reference";
        send_msg(fd, 1, ERROR, 0, why, (uint32_t)strlen(why));
        return 1;
    }
    /* WELCOME: the sizes it expects, then JSON about itself. */
    char welcome[256];
    uint16_t echo[4] = {(uint16_t)n_x, (uint16_t)n_u, (uint16_t)n_ref, 0};
    memcpy(welcome, echo, sizeof echo);
    int jn = snprintf(welcome + 8, sizeof welcome - 8,
                      "{\"name\": \"c-pitch\", \"software\": \"viper_peer.c\", "
                      "\"options\": {\"ka\": %g, \"kq\": %g}}", KA, KQ);
    send_msg(fd, (uint16_t)version, WELCOME, 0, welcome, (uint32_t)(8 + jn));

    /* STEP: f64 t_s, x_hat[n_x], surfaces[n_u], ref[n_ref], u_prev[n_u], lim_lo[n_u],
     * lim_hi[n_u]; COMMAND: f64 u[n_u]. */
    double step[256], u0[16], u[16];
    int have_u0 = 0;
    for (long k = 0;; k++) {
        if (read_all(fd, &h, sizeof h) < 0) { fprintf(stderr, "viper_peer: harness gone\n"); return 1; }
        if (h.length > MAX_PAYLOAD || read_all(fd, payload, h.length) < 0) return 1;
        if (h.type == BYE) return 0;
        if (h.type != STEP) { fprintf(stderr, "viper_peer: type %u\n", h.type); return 1; }
        memcpy(step, payload, sizeof(double) * (size_t)(1 + n_x + n_u + n_ref + 3 * n_u));
        const double *x = step + 1, *ref = step + 1 + n_x + n_u;
        const double *u_prev = ref + n_ref;
        if (!have_u0) { memcpy(u0, u_prev, sizeof(double) * (size_t)n_u); have_u0 = 1; }
        memcpy(u, u0, sizeof(double) * (size_t)n_u);
        u[i_elev] = u0[i_elev] + KA * (x[i_alpha] - ref[r_alpha]) + KQ * x[i_q];
        if (k == die_at) raise(SIGKILL);
        if (k == sleep_at) {
            struct timespec ts = {sleep_ms / 1000, (sleep_ms % 1000) * 1000000L};
            nanosleep(&ts, NULL);
        }
        if (k == garbage_at) {
            write_all(fd, "this is not a message of the protocol", 37);
            continue;
        }
        if (send_msg(fd, 1, COMMAND, h.seq, u, (uint32_t)(sizeof(double) * (size_t)n_u)) < 0)
            return 1;
    }
}
