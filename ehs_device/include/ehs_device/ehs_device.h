/* The rig I/O box's side of the bridge protocol (docs/protocol.md), portable C99.
 *
 * No allocation and no OS call: the caller owns the socket and hands every datagram that
 * arrived to ehs_device_receive(); once a period it calls ehs_device_tick(), which drives the
 * valve, samples the sensors and returns the MEASUREMENT to send. The rig is reached through
 * the hooks of ehs_device_hooks only (the time, the sensors, the valve, and the rest position
 * a RESET asks for). */
#ifndef EHS_DEVICE_H
#define EHS_DEVICE_H

#include <stddef.h>
#include <stdint.h>

#include "ehs_device/sha256.h"

#ifdef __cplusplus
extern "C" {
#endif

/* The packet (docs/protocol.md, "The packet"). */
#define EHS_BODY_BYTES 88u
#define EHS_PACKET_BYTES 120u            /* body + HMAC-SHA256 */
#define EHS_VERSION 1u
enum ehs_kind { EHS_MEASUREMENT = 1, EHS_COMMAND = 2, EHS_HEARTBEAT = 3, EHS_RESET = 4 };
enum ehs_flag { EHS_SAFE_HOLD = 1u, EHS_DEVICE_WATCHDOG = 2u, EHS_RESET_DONE = 4u };
#define EHS_WINDOW 64u                   /* sequence numbers remembered (duplicates) */
#define EHS_RESTART_GAP 100000u          /* a jump this large: the peer restarted */
#define EHS_MIN_KEY_BYTES 16u
#define EHS_MAX_KEY_BYTES 64u
#define EHS_OFFSET_BUCKETS 8u            /* the clock offset's window, in buckets */

typedef struct {
    uint8_t kind;
    uint16_t flags;
    uint64_t sequence;
    uint64_t timestamp_ns;
    uint64_t ref;
    double a, b, c, d;
    uint64_t ack;        /* MEASUREMENT with RESET_DONE: the ref of the RESET it answers */
} ehs_packet;

/* Why a received datagram was passed on or dropped (one counter each in ehs_link_counters). */
typedef enum {
    EHS_ACCEPTED = 0, EHS_DUPLICATED, EHS_REPLAYED, EHS_OUT_OF_ORDER, EHS_LATE, EHS_FORGED,
    EHS_UNAUTHENTICATED, EHS_MALFORMED, EHS_WRONG_SOURCE, EHS_OUTCOMES
} ehs_outcome;

typedef struct {
    uint64_t by_outcome[EHS_OUTCOMES];
    uint64_t lost;          /* gaps in the numbering */
    uint64_t restarts;      /* the peer came back with a new numbering */
} ehs_link_counters;

/* What changed that a log or an operator should hear of (bits, ehs_device_take_events). */
enum ehs_event {
    EHS_EVENT_WATCHDOG_ZERO = 1u,  /* the valve went to 0 V: no command in time */
    EHS_EVENT_RELEASED = 2u,       /* commands came back after the watchdog held the valve */
    EHS_EVENT_SAFE_HOLD = 4u,      /* the bridge's supervisor began to hold 0 V */
    EHS_EVENT_RESET = 8u           /* a RESET was obeyed */
};

typedef struct {
    uint64_t (*now_ns)(void *ctx);                 /* the device's monotonic clock [ns] */
    void (*read_sensors)(void *ctx, double *force_n, double *p1_pa, double *p2_pa);
    void (*write_valve)(void *ctx, double voltage_v); /* held for the coming period */
    /* Bring the rig to rest holding force_n [N], valve at 0 V; 0 when done. */
    int (*rest)(void *ctx, double force_n);
    void *ctx;
} ehs_device_hooks;

typedef struct {
    uint8_t key[EHS_MAX_KEY_BYTES];
    size_t key_bytes;
    uint64_t first_sequence;         /* e.g. wall-clock microseconds at start */
    uint64_t watchdog_ns;            /* 0 V after this long without a command [ns] */
    uint64_t max_age_ns;             /* drop commands older than this (offset-corrected) */
    uint64_t offset_window_ns;       /* the clock offset's window [ns] */
    double voltage_limit_v;          /* the valve's rating [V] */
    double max_reset_force_n;        /* RESETs to a force beyond this are ignored [N] */
} ehs_device_config;

/* The receiver's state for one peer (numbering, freshness). */
typedef struct {
    int64_t highest;                 /* -1 before the first packet */
    uint64_t seen;                   /* bit i: sequence highest - i was received */
    int64_t bucket_min[EHS_OFFSET_BUCKETS];  /* smallest delay per bucket [ns] */
    uint64_t bucket_index[EHS_OFFSET_BUCKETS]; /* which bucket of time each one holds */
    uint8_t bucket_used[EHS_OFFSET_BUCKETS];
    ehs_link_counters counters;
    int64_t offset_ns;               /* the sender clock's offset at the last packet in order
                                        (its age: arrival - timestamp - offset_ns) [ns] */
} ehs_filter;

typedef struct {
    ehs_device_config config;
    ehs_device_hooks hooks;
    ehs_filter filter;
    uint64_t sequence;               /* of the last packet sent */
    uint64_t sample;                 /* the sample counter (ref of each measurement) */
    double command_v;                /* the latest valid command [V] */
    double voltage_v;                /* what the valve holds now [V] */
    uint64_t last_command_ns;
    int have_command;
    int watchdog_on;
    int safe_hold_on;
    int reset_done;                  /* set RESET_DONE on the next measurement */
    uint64_t reset_ack;              /* ... and this RESET's number in its ack */
    uint64_t last_reset;             /* the number of the RESET last obeyed (0: none) */
    uint64_t commands;
    uint32_t events;                 /* ehs_event bits not taken yet */
} ehs_device;

/* Packing: the 120-byte datagram of p (HMAC with key), and the body's fields back. */
void ehs_pack(const ehs_packet *p, const uint8_t *key, size_t key_n,
              uint8_t out[EHS_PACKET_BYTES]);
void ehs_unpack_body(const uint8_t body[EHS_BODY_BYTES], ehs_packet *p);

/* The receiver: EHS_ACCEPTED and *out filled when the datagram passes (counted either way). */
ehs_outcome ehs_filter_accept(ehs_filter *f, const uint8_t *key, size_t key_n,
                              const uint8_t *data, size_t n, int from_peer, uint64_t now_ns,
                              uint64_t max_age_ns, uint64_t window_ns, ehs_packet *out);
void ehs_filter_init(ehs_filter *f);

/* Defaults of docs/protocol.md (watchdog 20 ms, max age 0.5 s, window 1 s). 0 when the key
 * is usable, -1 when it is shorter than EHS_MIN_KEY_BYTES or longer than EHS_MAX_KEY_BYTES. */
int ehs_device_config_init(ehs_device_config *c, const uint8_t *key, size_t key_n,
                           uint64_t first_sequence);
void ehs_device_init(ehs_device *d, const ehs_device_config *c, const ehs_device_hooks *h);

/* One datagram from the network; from_peer: it came from the bridge's address. */
ehs_outcome ehs_device_receive(ehs_device *d, const uint8_t *data, size_t n, int from_peer);

/* The ehs_event bits raised since the last call, cleared. */
uint32_t ehs_device_take_events(ehs_device *d);

/* One period: watchdog, valve, sensors; writes the MEASUREMENT to send into out. */
void ehs_device_tick(ehs_device *d, uint8_t out[EHS_PACKET_BYTES]);

/* sizeof of ehs_packet (0), ehs_device_config (1), ehs_device_hooks (2), ehs_filter (3),
 * ehs_device (4): for bindings that mirror these structs to check their layout. */
size_t ehs_struct_size(int which);

#ifdef __cplusplus
}
#endif
#endif
