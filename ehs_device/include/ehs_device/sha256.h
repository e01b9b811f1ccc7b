/* SHA-256 (FIPS 180-4) and HMAC-SHA256 (RFC 2104), portable C99, no allocation. */
#ifndef EHS_DEVICE_SHA256_H
#define EHS_DEVICE_SHA256_H

#include <stddef.h>
#include <stdint.h>

#define EHS_SHA256_BYTES 32u
#define EHS_SHA256_BLOCK 64u

typedef struct {
    uint32_t h[8];
    uint64_t length_bytes;       /* bytes hashed so far */
    uint8_t block[EHS_SHA256_BLOCK];
    size_t used;                 /* bytes waiting in block */
} ehs_sha256;

void ehs_sha256_init(ehs_sha256 *s);
void ehs_sha256_update(ehs_sha256 *s, const uint8_t *data, size_t n);
void ehs_sha256_final(ehs_sha256 *s, uint8_t out[EHS_SHA256_BYTES]);

/* HMAC-SHA256 of data[0..n) with key[0..key_n) (any length; longer than a block is hashed). */
void ehs_hmac_sha256(const uint8_t *key, size_t key_n, const uint8_t *data, size_t n,
                     uint8_t out[EHS_SHA256_BYTES]);

#endif
