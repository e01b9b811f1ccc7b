/* The I/O box's side of the protocol: packing, the receiver's checks, the watchdog, RESET.
 * Each rule cites the section of docs/protocol.md it implements. */
#include "ehs_device/ehs_device.h"

#include <math.h>
#include <string.h>

static const uint8_t MAGIC[4] = {'E', 'H', 'S', '1'};

/* Little-endian fields whatever the host's byte order ("The packet"). */
static void put_u64(uint8_t *dst, uint64_t v) {
    unsigned i;
    for (i = 0; i < 8; ++i) dst[i] = (uint8_t)(v >> (8u * i));
}

static uint64_t get_u64(const uint8_t *src) {
    uint64_t v = 0;
    unsigned i;
    for (i = 0; i < 8; ++i) v |= (uint64_t)src[i] << (8u * i);
    return v;
}

/* IEEE-754 binary64: the double's bits as they are (C99 Annex F hosts; memcpy, no aliasing). */
static void put_f64(uint8_t *dst, double x) {
    uint64_t bits;
    memcpy(&bits, &x, sizeof bits);
    put_u64(dst, bits);
}

static double get_f64(const uint8_t *src) {
    uint64_t bits = get_u64(src);
    double x;
    memcpy(&x, &bits, sizeof x);
    return x;
}

void ehs_pack(const ehs_packet *p, const uint8_t *key, size_t key_n,
              uint8_t out[EHS_PACKET_BYTES]) {
    memset(out, 0, EHS_BODY_BYTES);  /* reserved bytes 72..87 are zero */
    memcpy(out, MAGIC, 4);
    out[4] = EHS_VERSION;
    out[5] = p->kind;
    out[6] = (uint8_t)(p->flags & 0xffu);
    out[7] = (uint8_t)(p->flags >> 8);
    put_u64(out + 8, p->sequence);
    put_u64(out + 16, p->timestamp_ns);
    put_u64(out + 24, p->ref);
    put_f64(out + 32, p->a);
    put_f64(out + 40, p->b);
    put_f64(out + 48, p->c);
    put_f64(out + 56, p->d);
    put_u64(out + 64, p->ack);
    ehs_hmac_sha256(key, key_n, out, EHS_BODY_BYTES, out + EHS_BODY_BYTES);
}

void ehs_unpack_body(const uint8_t body[EHS_BODY_BYTES], ehs_packet *p) {
    p->kind = body[5];
    p->flags = (uint16_t)(body[6] | body[7] << 8);
    p->sequence = get_u64(body + 8);
    p->timestamp_ns = get_u64(body + 16);
    p->ref = get_u64(body + 24);
    p->a = get_f64(body + 32);
    p->b = get_f64(body + 40);
    p->c = get_f64(body + 48);
    p->d = get_f64(body + 56);
    p->ack = get_u64(body + 64);
}

void ehs_filter_init(ehs_filter *f) {
    memset(f, 0, sizeof *f);
    f->highest = -1;
}

/* A MAC compared in time independent of where it differs (no timing oracle for a forger). */
static int same_mac(const uint8_t *x, const uint8_t *y) {
    uint8_t diff = 0;
    unsigned i;
    for (i = 0; i < EHS_SHA256_BYTES; ++i) diff |= (uint8_t)(x[i] ^ y[i]);
    return diff == 0;
}

/* "Numbering and freshness": newer than every number passed, or counted by why not. */
static ehs_outcome in_order(ehs_filter *f, uint64_t seq) {
    ehs_link_counters *c = &f->counters;
    uint64_t back;
    if (f->highest < 0 || seq > (uint64_t)f->highest) {
        if (f->highest >= 0) {
            uint64_t step = seq - (uint64_t)f->highest;
            uint64_t gap = step - 1u;
            if (gap > EHS_RESTART_GAP) {
                c->restarts += 1u;  /* numbering from the peer's clock: not losses */
                f->seen = ~(uint64_t)0;  /* a new numbering: older numbers count as seen */
            } else {
                c->lost += gap;
                f->seen = step >= EHS_WINDOW ? 1u : (f->seen << step) | 1u;
            }
        } else {
            f->seen = ~(uint64_t)0;  /* before the first packet, older numbers count as seen */
        }
        f->highest = (int64_t)seq;
        return EHS_ACCEPTED;
    }
    back = (uint64_t)f->highest - seq;
    if (back >= EHS_WINDOW) return EHS_REPLAYED;
    if (f->seen >> back & 1u) return EHS_DUPLICATED;
    f->seen |= (uint64_t)1 << back;  /* counted lost when the gap appeared: it came, late */
    c->lost -= 1u;
    return EHS_OUT_OF_ORDER;
}

/* The sender clock's offset: the smallest delay over the last window of arrivals, kept as
 * the minimum of each of EHS_OFFSET_BUCKETS slices of the window (no allocation; the Python
 * side keeps every candidate, the difference is at most one slice of the window). */
static int64_t clock_offset(ehs_filter *f, uint64_t now_ns, int64_t delay_ns,
                            uint64_t window_ns) {
    uint64_t width = window_ns / EHS_OFFSET_BUCKETS;
    uint64_t idx, slot;
    int64_t best = delay_ns;
    unsigned i;
    if (width == 0) width = 1;
    idx = now_ns / width;
    slot = idx % EHS_OFFSET_BUCKETS;
    if (!f->bucket_used[slot] || f->bucket_index[slot] != idx) {
        f->bucket_used[slot] = 1;
        f->bucket_index[slot] = idx;
        f->bucket_min[slot] = delay_ns;
    } else if (delay_ns < f->bucket_min[slot]) {
        f->bucket_min[slot] = delay_ns;
    }
    for (i = 0; i < EHS_OFFSET_BUCKETS; ++i) {
        if (f->bucket_used[i] && idx - f->bucket_index[i] < EHS_OFFSET_BUCKETS &&
            f->bucket_min[i] < best)
            best = f->bucket_min[i];
    }
    return best;
}

ehs_outcome ehs_filter_accept(ehs_filter *f, const uint8_t *key, size_t key_n,
                              const uint8_t *data, size_t n, int from_peer, uint64_t now_ns,
                              uint64_t max_age_ns, uint64_t window_ns, ehs_packet *out) {
    uint8_t mac[EHS_SHA256_BYTES];
    ehs_outcome o;
    int64_t delay, offset;
    if (!from_peer) {
        o = EHS_WRONG_SOURCE;
    } else if (n == EHS_BODY_BYTES && memcmp(data, MAGIC, 4) == 0) {
        o = EHS_UNAUTHENTICATED;
    } else if (n != EHS_PACKET_BYTES || memcmp(data, MAGIC, 4) != 0) {
        o = EHS_MALFORMED;
    } else {
        ehs_hmac_sha256(key, key_n, data, EHS_BODY_BYTES, mac);
        if (!same_mac(mac, data + EHS_BODY_BYTES)) {
            o = EHS_FORGED;
        } else if (data[4] != EHS_VERSION || data[5] < EHS_MEASUREMENT || data[5] > EHS_RESET) {
            o = EHS_MALFORMED;
        } else {
            ehs_unpack_body(data, out);
            o = in_order(f, out->sequence);
            if (o == EHS_ACCEPTED) {
                delay = (int64_t)(now_ns - out->timestamp_ns);
                offset = clock_offset(f, now_ns, delay, window_ns);
                f->offset_ns = offset;
                if ((uint64_t)(delay - offset) > max_age_ns) o = EHS_LATE;
            }
        }
    }
    f->counters.by_outcome[o] += 1u;
    return o;
}

int ehs_device_config_init(ehs_device_config *c, const uint8_t *key, size_t key_n,
                           uint64_t first_sequence) {
    memset(c, 0, sizeof *c);
    if (key_n < EHS_MIN_KEY_BYTES || key_n > EHS_MAX_KEY_BYTES) return -1;
    memcpy(c->key, key, key_n);
    c->key_bytes = key_n;
    c->first_sequence = first_sequence;
    c->watchdog_ns = 20000000u;        /* 20 ms: 20 periods at 1 kHz */
    c->max_age_ns = 500000000u;        /* 0.5 s */
    c->offset_window_ns = 1000000000u; /* 1 s */
    c->voltage_limit_v = 10.0;
    c->max_reset_force_n = 1e300;
    return 0;
}

void ehs_device_init(ehs_device *d, const ehs_device_config *c, const ehs_device_hooks *h) {
    memset(d, 0, sizeof *d);
    d->config = *c;
    d->hooks = *h;
    ehs_filter_init(&d->filter);
    d->sequence = c->first_sequence;
}

uint32_t ehs_device_take_events(ehs_device *d) {
    uint32_t e = d->events;
    d->events = 0;
    return e;
}

ehs_outcome ehs_device_receive(ehs_device *d, const uint8_t *data, size_t n, int from_peer) {
    const ehs_device_config *c = &d->config;
    uint64_t now = d->hooks.now_ns(d->hooks.ctx);
    ehs_packet p;
    ehs_outcome o = ehs_filter_accept(&d->filter, c->key, c->key_bytes, data, n, from_peer,
                                      now, c->max_age_ns, c->offset_window_ns, &p);
    if (o != EHS_ACCEPTED) return o;
    if (p.kind == EHS_COMMAND) {
        /* "What each side sends": the latest valid command wins; not finite is 0 V. */
        double v = isfinite(p.a) ? p.a : 0.0;
        int hold = (p.flags & EHS_SAFE_HOLD) != 0;
        if (v > c->voltage_limit_v) v = c->voltage_limit_v;
        if (v < -c->voltage_limit_v) v = -c->voltage_limit_v;
        d->command_v = v;
        d->last_command_ns = now;
        d->have_command = 1;
        d->commands += 1u;
        if (hold && !d->safe_hold_on) d->events |= EHS_EVENT_SAFE_HOLD;
        d->safe_hold_on = hold;
    } else if (p.kind == EHS_HEARTBEAT) {
        d->command_v = 0.0;  /* alive, 0 V */
        d->last_command_ns = now;
        d->have_command = 1;
    } else if (p.kind == EHS_RESET && isfinite(p.a) && p.a < c->max_reset_force_n &&
               p.a > -c->max_reset_force_n) {
        /* "RESET": a retry of the RESET last obeyed is acknowledged again, not obeyed again */
        if (p.ref != 0 && p.ref == d->last_reset) {
            d->reset_done = 1;
            d->reset_ack = p.ref;
        } else if (d->hooks.rest(d->hooks.ctx, p.a) == 0) {
            d->command_v = d->voltage_v = 0.0;
            d->last_reset = p.ref;
            d->reset_done = 1;
            d->reset_ack = p.ref;
            d->events |= EHS_EVENT_RESET;
        }
    }
    return o;
}

void ehs_device_tick(ehs_device *d, uint8_t out[EHS_PACKET_BYTES]) {
    uint64_t now = d->hooks.now_ns(d->hooks.ctx);
    /* "The device's watchdog": 0 V without a command for watchdog_ns; it does not latch. */
    int safe = !d->have_command || (int64_t)(now - d->last_command_ns) > (int64_t)d->config.watchdog_ns;
    double v = safe ? 0.0 : d->command_v;
    ehs_packet m;
    if (safe && !d->watchdog_on && d->have_command) d->events |= EHS_EVENT_WATCHDOG_ZERO;
    else if (d->watchdog_on && !safe) d->events |= EHS_EVENT_RELEASED;
    d->watchdog_on = safe;
    d->voltage_v = v;
    d->hooks.write_valve(d->hooks.ctx, v);
    d->sample += 1u;
    memset(&m, 0, sizeof m);
    d->hooks.read_sensors(d->hooks.ctx, &m.a, &m.b, &m.c);
    m.kind = EHS_MEASUREMENT;
    m.flags = (uint16_t)((safe ? EHS_DEVICE_WATCHDOG : 0u) | (d->reset_done ? EHS_RESET_DONE : 0u));
    m.ack = d->reset_done ? d->reset_ack : 0u;
    d->reset_done = 0;
    m.sequence = ++d->sequence;
    m.timestamp_ns = now;
    m.ref = d->sample;
    m.d = d->voltage_v;
    ehs_pack(&m, d->config.key, d->config.key_bytes, out);
}

size_t ehs_struct_size(int which) {
    switch (which) {
    case 0: return sizeof(ehs_packet);
    case 1: return sizeof(ehs_device_config);
    case 2: return sizeof(ehs_device_hooks);
    case 3: return sizeof(ehs_filter);
    case 4: return sizeof(ehs_device);
    default: return 0;
    }
}
