/* box_key.h: the packed (depth, ID) keys of per-box dispatch (trace_box.cl), written by an atomic min.
 *
 * BOX_KEY64=1 (cl_khr_int64_extended_atomics): key = as_uint(t) << 32 | id. A non-negative float's bits order
 * as its value, so atom_min keeps the nearest hit and, at equal depth, the lowest ID (the fullscreen union's
 * tie rule). BOX_KEY64=0: a 32-bit key, (as_uint(t) >> (ID_BITS - 1)) << ID_BITS | id: the sign bit (always 0)
 * and the low ID_BITS - 1 mantissa bits are dropped, so depth is truncated (never rounded up) to a relative
 * step of 2^-(24 - ID_BITS) (2^-16 with 8-bit IDs, 2^-8 with 16-bit), and hits within one step tie to the
 * lowest ID. Either way KEY_FAR (all bits set) is "no hit"; key_write packs only finite t >= 0 (a NaN, an
 * infinity or a negative t never reaches a key), and depth 0 (the eye inside a solid) packs as 0 | id.
 * KEY_READ is an atomic read (an add of 0): a plain load would race with other work-items' atom_min in the
 * same launch (harmless, keys only decrease, but a data race all the same, and Oclgrind reports it).
 *
 * Needs: BOX_KEY64 (the device's atomics: hostsched/stages/trace_box.py), ID_BITS.
 */
#ifndef CLSDF_BOX_KEY_H
#define CLSDF_BOX_KEY_H

#include "features.h"

#if BOX_KEY64
#pragma OPENCL EXTENSION cl_khr_int64_base_atomics : enable
#pragma OPENCL EXTENSION cl_khr_int64_extended_atomics : enable
typedef ulong key_t;
#define KEY_FAR 0xFFFFFFFFFFFFFFFFUL
/* The sign bit is cleared: -0.0 (which passes t >= 0) packs as 0. */
inline key_t key_pack(float t, uint id) { return ((ulong)(as_uint(t) & 0x7FFFFFFFu) << 32) | (ulong)id; }
inline float key_depth(key_t k) { return as_float((uint)(k >> 32)); }
inline uint key_id(key_t k) { return (uint)(k & 0xFFFFFFFFUL); }
#define KEY_MIN(p, k) atom_min((p), (k))
#define KEY_READ(p) atom_add((p), 0UL)
#else
typedef uint key_t;
#define KEY_FAR 0xFFFFFFFFu
#define KEY_ID_MASK ((1u << ID_BITS) - 1u)
inline key_t key_pack(float t, uint id) { return (((as_uint(t) & 0x7FFFFFFFu) >> (ID_BITS - 1)) << ID_BITS) | id; }
inline float key_depth(key_t k) { return as_float((k >> ID_BITS) << (ID_BITS - 1)); }
inline uint key_id(key_t k) { return k & KEY_ID_MASK; }
#define KEY_MIN(p, k) atomic_min((p), (k))
#define KEY_READ(p) atomic_add((p), 0u)
#endif

/* Finite and not negative: NaN fails both comparisons. */
inline int key_valid(float t) { return t >= 0.0f && t <= MAXFLOAT; }

inline void key_write(__global key_t *p, float t, uint id) {
    if (key_valid(t)) KEY_MIN(p, key_pack(t, id));
}
#endif
