/* SHA-256 (FIPS 180-4, section 6.2) and HMAC (RFC 2104), written here because a rig's
 * microcontroller has no OpenSSL: portable C99, byte order independent of the host, no
 * allocation. tests/test_device_c.py checks both against Python's hashlib and hmac. */
#include "ehs_device/sha256.h"

#include <string.h>

static const uint32_t K[64] = {
    0x428a2f98u, 0x71374491u, 0xb5c0fbcfu, 0xe9b5dba5u, 0x3956c25bu, 0x59f111f1u, 0x923f82a4u,
    0xab1c5ed5u, 0xd807aa98u, 0x12835b01u, 0x243185beu, 0x550c7dc3u, 0x72be5d74u, 0x80deb1feu,
    0x9bdc06a7u, 0xc19bf174u, 0xe49b69c1u, 0xefbe4786u, 0x0fc19dc6u, 0x240ca1ccu, 0x2de92c6fu,
    0x4a7484aau, 0x5cb0a9dcu, 0x76f988dau, 0x983e5152u, 0xa831c66du, 0xb00327c8u, 0xbf597fc7u,
    0xc6e00bf3u, 0xd5a79147u, 0x06ca6351u, 0x14292967u, 0x27b70a85u, 0x2e1b2138u, 0x4d2c6dfcu,
    0x53380d13u, 0x650a7354u, 0x766a0abbu, 0x81c2c92eu, 0x92722c85u, 0xa2bfe8a1u, 0xa81a664bu,
    0xc24b8b70u, 0xc76c51a3u, 0xd192e819u, 0xd6990624u, 0xf40e3585u, 0x106aa070u, 0x19a4c116u,
    0x1e376c08u, 0x2748774cu, 0x34b0bcb5u, 0x391c0cb3u, 0x4ed8aa4au, 0x5b9cca4fu, 0x682e6ff3u,
    0x748f82eeu, 0x78a5636fu, 0x84c87814u, 0x8cc70208u, 0x90befffau, 0xa4506cebu, 0xbef9a3f7u,
    0xc67178f2u};

static uint32_t rotr(uint32_t x, unsigned n) { return (x >> n) | (x << (32u - n)); }

static void compress(uint32_t h[8], const uint8_t block[EHS_SHA256_BLOCK]) {
    uint32_t w[64];
    uint32_t a, b, c, d, e, f, g, hh;
    unsigned t;
    for (t = 0; t < 16; ++t) {
        w[t] = (uint32_t)block[4 * t] << 24 | (uint32_t)block[4 * t + 1] << 16 |
               (uint32_t)block[4 * t + 2] << 8 | (uint32_t)block[4 * t + 3];
    }
    for (t = 16; t < 64; ++t) {
        uint32_t s0 = rotr(w[t - 15], 7) ^ rotr(w[t - 15], 18) ^ (w[t - 15] >> 3);
        uint32_t s1 = rotr(w[t - 2], 17) ^ rotr(w[t - 2], 19) ^ (w[t - 2] >> 10);
        w[t] = w[t - 16] + s0 + w[t - 7] + s1;
    }
    a = h[0]; b = h[1]; c = h[2]; d = h[3]; e = h[4]; f = h[5]; g = h[6]; hh = h[7];
    for (t = 0; t < 64; ++t) {
        uint32_t t1 = hh + (rotr(e, 6) ^ rotr(e, 11) ^ rotr(e, 25)) + ((e & f) ^ (~e & g)) +
                      K[t] + w[t];
        uint32_t t2 = (rotr(a, 2) ^ rotr(a, 13) ^ rotr(a, 22)) + ((a & b) ^ (a & c) ^ (b & c));
        hh = g; g = f; f = e; e = d + t1; d = c; c = b; b = a; a = t1 + t2;
    }
    h[0] += a; h[1] += b; h[2] += c; h[3] += d; h[4] += e; h[5] += f; h[6] += g; h[7] += hh;
}

void ehs_sha256_init(ehs_sha256 *s) {
    static const uint32_t H0[8] = {0x6a09e667u, 0xbb67ae85u, 0x3c6ef372u, 0xa54ff53au,
                                   0x510e527fu, 0x9b05688cu, 0x1f83d9abu, 0x5be0cd19u};
    memcpy(s->h, H0, sizeof H0);
    s->length_bytes = 0;
    s->used = 0;
}

void ehs_sha256_update(ehs_sha256 *s, const uint8_t *data, size_t n) {
    s->length_bytes += n;
    while (n > 0) {
        size_t take = EHS_SHA256_BLOCK - s->used;
        if (take > n) take = n;
        memcpy(s->block + s->used, data, take);
        s->used += take;
        data += take;
        n -= take;
        if (s->used == EHS_SHA256_BLOCK) {
            compress(s->h, s->block);
            s->used = 0;
        }
    }
}

void ehs_sha256_final(ehs_sha256 *s, uint8_t out[EHS_SHA256_BYTES]) {
    uint64_t bits = s->length_bytes * 8u;
    unsigned i;
    s->block[s->used++] = 0x80u;
    if (s->used > EHS_SHA256_BLOCK - 8u) {  /* no room for the length: one more block */
        memset(s->block + s->used, 0, EHS_SHA256_BLOCK - s->used);
        compress(s->h, s->block);
        s->used = 0;
    }
    memset(s->block + s->used, 0, EHS_SHA256_BLOCK - 8u - s->used);
    for (i = 0; i < 8; ++i) s->block[EHS_SHA256_BLOCK - 1u - i] = (uint8_t)(bits >> (8u * i));
    compress(s->h, s->block);
    for (i = 0; i < 32; ++i) out[i] = (uint8_t)(s->h[i / 4] >> (24u - 8u * (i % 4)));
}

void ehs_hmac_sha256(const uint8_t *key, size_t key_n, const uint8_t *data, size_t n,
                     uint8_t out[EHS_SHA256_BYTES]) {
    uint8_t k[EHS_SHA256_BLOCK];
    uint8_t pad[EHS_SHA256_BLOCK];
    uint8_t inner[EHS_SHA256_BYTES];
    ehs_sha256 s;
    unsigned i;
    memset(k, 0, sizeof k);
    if (key_n > EHS_SHA256_BLOCK) {
        ehs_sha256_init(&s);
        ehs_sha256_update(&s, key, key_n);
        ehs_sha256_final(&s, k);
    } else {
        memcpy(k, key, key_n);
    }
    for (i = 0; i < EHS_SHA256_BLOCK; ++i) pad[i] = (uint8_t)(k[i] ^ 0x36u);
    ehs_sha256_init(&s);
    ehs_sha256_update(&s, pad, sizeof pad);
    ehs_sha256_update(&s, data, n);
    ehs_sha256_final(&s, inner);
    for (i = 0; i < EHS_SHA256_BLOCK; ++i) pad[i] = (uint8_t)(k[i] ^ 0x5cu);
    ehs_sha256_init(&s);
    ehs_sha256_update(&s, pad, sizeof pad);
    ehs_sha256_update(&s, inner, sizeof inner);
    ehs_sha256_final(&s, out);
}
