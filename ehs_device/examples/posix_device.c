/* A POSIX I/O box around the protocol core: the socket, the period's clock and the key file
 * are this file's; the rig is reached only through the four hooks below. Replace their
 * bodies with your DAQ's calls (they read 0 and remember the valve voltage here), or run it
 * as it is to check a bridge's link: every period it sends a measurement, and its watchdog
 * reports each 0 V on stdout as sim_device does.
 *
 *   ehs_device_posix --key-file rig.key [--bind 127.0.0.1:47111] [--bridge 127.0.0.1:47110]
 *                    [--period-us 1000] [--watchdog-ms 20] [--voltage-limit 10]
 *                    [--periods N]   (stop after N periods; 0: run until SIGINT/SIGTERM)
 */
#define _POSIX_C_SOURCE 200809L
#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "ehs_device/ehs_device.h"

static volatile sig_atomic_t stop_requested = 0;
static void on_signal(int sig) { (void)sig; stop_requested = 1; }

typedef struct { double valve_v; } rig;  /* what a real box would hold: the DAQ's handle */

static uint64_t clock_ns(clockid_t id) {
    struct timespec t;
    clock_gettime(id, &t);
    return (uint64_t)t.tv_sec * 1000000000u + (uint64_t)t.tv_nsec;
}

/* --- the hooks: the only place the rig is touched ------------------------------------ */
static uint64_t hook_now_ns(void *ctx) { (void)ctx; return clock_ns(CLOCK_MONOTONIC); }
static void hook_read_sensors(void *ctx, double *force_n, double *p1_pa, double *p2_pa) {
    (void)ctx;  /* your load cell [N] and pressure transducers [Pa, gauge] */
    *force_n = 0.0; *p1_pa = 0.0; *p2_pa = 0.0;
}
static void hook_write_valve(void *ctx, double voltage_v) {
    ((rig *)ctx)->valve_v = voltage_v;  /* your valve amplifier's DAC [V] */
}
static int hook_rest(void *ctx, double force_n) {
    (void)force_n;  /* your homing routine: come to rest holding force_n, valve at 0 V */
    ((rig *)ctx)->valve_v = 0.0;
    return 0;
}

static int die(const char *what) {
    fprintf(stderr, "error: %s\n", what);
    return 2;
}

static int parse_endpoint(const char *text, struct sockaddr_in *out) {
    char host[64];
    const char *colon = strrchr(text, ':');
    size_t n;
    if (colon == NULL || (n = (size_t)(colon - text)) == 0 || n >= sizeof host) return -1;
    memcpy(host, text, n);
    host[n] = '\0';
    memset(out, 0, sizeof *out);
    out->sin_family = AF_INET;
    out->sin_port = htons((uint16_t)atoi(colon + 1));
    if (inet_pton(AF_INET, host, &out->sin_addr) != 1 || out->sin_port == 0) return -1;
    /* docs/protocol.md, "Transport": never the wildcard address */
    return out->sin_addr.s_addr == htonl(INADDR_ANY) ? -1 : 0;
}

/* The key file's bytes with the whitespace around them stripped ("The key"). */
static int load_key(const char *path, uint8_t *key, size_t *key_n) {
    uint8_t raw[256];
    struct stat st;
    size_t n, lo = 0;
    FILE *f;
    if (stat(path, &st) != 0) return -1;
    if (st.st_mode & 077) return -2;
    if ((f = fopen(path, "rb")) == NULL) return -1;
    n = fread(raw, 1, sizeof raw, f);
    fclose(f);
    while (lo < n && (raw[lo] == ' ' || raw[lo] == '\n' || raw[lo] == '\t' || raw[lo] == '\r'))
        ++lo;
    while (n > lo && (raw[n - 1] == ' ' || raw[n - 1] == '\n' || raw[n - 1] == '\t' ||
                      raw[n - 1] == '\r'))
        --n;
    if (n - lo < EHS_MIN_KEY_BYTES || n - lo > EHS_MAX_KEY_BYTES) return -3;
    memcpy(key, raw + lo, n - lo);
    *key_n = n - lo;
    return 0;
}

int main(int argc, char **argv) {
    const char *key_file = NULL, *bind_text = "127.0.0.1:47111", *bridge_text = "127.0.0.1:47110";
    long period_us = 1000, periods = 0, done = 0;
    double watchdog_ms = 20.0, voltage_limit = 10.0;
    struct sockaddr_in bind_addr, bridge_addr, from;
    uint8_t key[EHS_MAX_KEY_BYTES], buf[2048], out[EHS_PACKET_BYTES];
    size_t key_n = 0;
    ehs_device_config cfg;
    ehs_device_hooks hooks;
    ehs_device dev;
    rig box = {0.0};
    struct timespec next;
    int sock, i, k;
    for (i = 1; i + 1 < argc; i += 2) {
        if (strcmp(argv[i], "--key-file") == 0) key_file = argv[i + 1];
        else if (strcmp(argv[i], "--bind") == 0) bind_text = argv[i + 1];
        else if (strcmp(argv[i], "--bridge") == 0) bridge_text = argv[i + 1];
        else if (strcmp(argv[i], "--period-us") == 0) period_us = atol(argv[i + 1]);
        else if (strcmp(argv[i], "--watchdog-ms") == 0) watchdog_ms = atof(argv[i + 1]);
        else if (strcmp(argv[i], "--voltage-limit") == 0) voltage_limit = atof(argv[i + 1]);
        else if (strcmp(argv[i], "--periods") == 0) periods = atol(argv[i + 1]);
        else return die("unknown option (see the comment at the top of posix_device.c)");
    }
    if (i != argc) return die("every option takes a value");
    if (key_file == NULL) return die("--key-file is required");
    if ((k = load_key(key_file, key, &key_n)) != 0)
        return die(k == -2 ? "the key file is readable by group or others: chmod 600 it"
                   : k == -3 ? "the key must be 16 to 64 bytes"
                             : "cannot read the key file");
    if (parse_endpoint(bind_text, &bind_addr) || parse_endpoint(bridge_text, &bridge_addr))
        return die("addresses are IPv4 HOST:PORT, not the wildcard address");
    if (period_us <= 0 || watchdog_ms <= 0.0 || voltage_limit <= 0.0)
        return die("--period-us, --watchdog-ms and --voltage-limit must be positive");
    ehs_device_config_init(&cfg, key, key_n, clock_ns(CLOCK_REALTIME) / 1000u);
    cfg.watchdog_ns = (uint64_t)(watchdog_ms * 1e6);
    cfg.voltage_limit_v = voltage_limit;
    hooks.now_ns = hook_now_ns;
    hooks.read_sensors = hook_read_sensors;
    hooks.write_valve = hook_write_valve;
    hooks.rest = hook_rest;
    hooks.ctx = &box;
    ehs_device_init(&dev, &cfg, &hooks);

    if ((sock = socket(AF_INET, SOCK_DGRAM, 0)) < 0) return die("no UDP socket");
    if (bind(sock, (struct sockaddr *)&bind_addr, sizeof bind_addr) != 0)
        return die("cannot bind the device's address");
    fcntl(sock, F_SETFL, O_NONBLOCK);
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    printf("C device on %s, bridge %s, watchdog %g ms\n", bind_text, bridge_text, watchdog_ms);
    fflush(stdout);

    clock_gettime(CLOCK_MONOTONIC, &next);
    while (!stop_requested && (periods == 0 || done < periods)) {
        uint32_t events;
        for (;;) {  /* 1. every datagram that arrived */
            socklen_t len = sizeof from;
            ssize_t n = recvfrom(sock, buf, sizeof buf, 0, (struct sockaddr *)&from, &len);
            if (n < 0) break;
            ehs_device_receive(&dev, buf, (size_t)n,
                               from.sin_addr.s_addr == bridge_addr.sin_addr.s_addr &&
                                   from.sin_port == bridge_addr.sin_port);
        }
        ehs_device_tick(&dev, out);  /* 2-4. watchdog, valve, sensors */
        sendto(sock, out, sizeof out, 0, (struct sockaddr *)&bridge_addr, sizeof bridge_addr);
        events = ehs_device_take_events(&dev);
        if (events & (EHS_EVENT_WATCHDOG_ZERO | EHS_EVENT_SAFE_HOLD))
            printf("valve at 0 V at monotonic %.6f s (%s)\n", (double)clock_ns(CLOCK_MONOTONIC) * 1e-9,
                   events & EHS_EVENT_WATCHDOG_ZERO ? "device watchdog" : "bridge safe hold");
        if (events & EHS_EVENT_RELEASED)
            printf("valve released at monotonic %.6f s (released: commands again)\n",
                   (double)clock_ns(CLOCK_MONOTONIC) * 1e-9);
        if (events) fflush(stdout);
        ++done;
        next.tv_nsec += period_us * 1000L;
        while (next.tv_nsec >= 1000000000L) { next.tv_nsec -= 1000000000L; ++next.tv_sec; }
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL) == EINTR &&
               !stop_requested) {
        }
    }
    printf("C device stopped after %ld periods (%llu commands accepted)\n", done,
           (unsigned long long)dev.commands);
    close(sock);
    return 0;
}
