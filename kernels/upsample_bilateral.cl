/* upsample_bilateral.cl: the bilateral method of upsample.cl in ray-packet form (PW > 1 devices).
 *
 * Reads:  planes x (lh, lw) uchar factors (lo), and planes2 more (lo2: a second set, the same weights);
 *         full-resolution depth and normal; each low-resolution sample's point and decoded normal
 *         (upsample.cl upsample_samples); the spatial weights by pixel residue (wtab); and optionally a set
 *         at another divisor with its own samples and weights (the _b arguments)
 * Writes: planes x (height, width) uchar factors (out; the second set to out2, the other divisor's to
 *         out_b); 255 where the full-resolution ray missed
 * Grid:   2-D, one work-item per TILE_W x TILE_H pixel tile (platform.h), padded to the work-group size;
 *         out-of-image lanes are masked.
 * Needs:  PW, CLSDF_BUILTINS, ID_BITS, SAMPLES_SOA (up_samples.h)
 *
 * The same weights, taps, fallback and sums, in the same order, as upsample.cl's upsample_bilateral_px (its
 * comment has the method): there one pixel is one work-item, and the per-pixel loops over the normal power
 * and the planes keep PoCL from vectorizing across work-items, so the CPU ran it one pixel at a time. Here the
 * lanes are the pixels: the arithmetic is vector code, the taps' reads are per-lane loads, or with SAMPLES_SOA
 * (AVX2) picks from one 4x4 window per packet (bilateral_set).
 */
#include "platform.h"
#include "features.h"
#include "gbuffer.h"
#include "up_samples.h"

/* The sample values one tap weighs, per lane: point, depth (< 0: missed) and normal. */
typedef struct {
    V3 p;
    VF t;
    V3 n;
} Tap;

/* Tap values from the sample at each lane's index kk (spos, snrm: upsample.cl upsample_samples' planes). */
inline Tap tap_gather(VI kk, __global const float *spos, __global const float *snrm, size_t low) {
    Tap s;
    for (int l = 0; l < PW; ++l) {
        const int k = LANEI(kk, l);
        const float4 a = sample_point(spos, k, low);
        const float3 b = sample_normal(snrm, k, low);
        LANE(s.p.x, l) = a.x;
        LANE(s.p.y, l) = a.y;
        LANE(s.p.z, l) = a.z;
        LANE(s.t, l) = a.w;
        LANE(s.n.x, l) = b.x;
        LANE(s.n.y, l) = b.y;
        LANE(s.n.z, l) = b.z;
    }
    return s;
}

/* Each lane's window entry q (0..15) from a 4x4 window of samples: two permutes and a blend, on the planes of
 * SAMPLES_SOA (the device profile's permute: AVX2 at PW 8). With CLSDF_BUILTINS (PoCL) the AVX2 builtin, since
 * PoCL's shuffle() is an out-of-line call (the room's upsampling 2.2x the builtin's time); else shuffle() of a
 * float8, which Intel's compiler makes a permute (0.78x the per-lane loads; of a float16, 1.07x). The window is two
 * float8 (rows 0-1, 2-3): a float16 would pass between functions in memory on AVX2 (clang's -Wpsabi note). */
#if SAMPLES_SOA
#if PW != 8
#error "SAMPLES_SOA needs PW 8 (hostsched/stages/upsample.py)"
#endif
typedef struct {
    float8 lo, hi; /* entries 4 * row + column: rows 0 and 1, rows 2 and 3 */
} Window;

/* Rows j_lo..j_lo + 3, columns i_lo..i_lo + 3 of plane src, every sample inside the image (the caller
 * checks). */
inline Window window_f(__global const float *src, int lw, int i_lo, int j_lo) {
    __global const float *r = src + (size_t)j_lo * lw + i_lo;
    Window w;
    w.lo = (float8)(r[0], r[1], r[2], r[3], r[lw], r[lw + 1], r[lw + 2], r[lw + 3]);
    r += 2 * lw;
    w.hi = (float8)(r[0], r[1], r[2], r[3], r[lw], r[lw + 1], r[lw + 2], r[lw + 3]);
    return w;
}
inline Window window_u8(__global const uchar *src, int lw, int i_lo, int j_lo) {
    __global const uchar *r = src + (size_t)j_lo * lw + i_lo;
    Window w;
    w.lo = convert_float8((uchar8)(r[0], r[1], r[2], r[3], r[lw], r[lw + 1], r[lw + 2], r[lw + 3]));
    r += 2 * lw;
    w.hi = convert_float8((uchar8)(r[0], r[1], r[2], r[3], r[lw], r[lw + 1], r[lw + 2], r[lw + 3]));
    return w;
}
inline VF window_pick(Window w, VI q) {
    const VI q7 = q & 7;
#if CLSDF_BUILTINS
    return select(__builtin_ia32_permvarsf256(w.lo, q7), __builtin_ia32_permvarsf256(w.hi, q7), q > 7);
#else
    return select(shuffle(w.lo, as_uint8(q7)), shuffle(w.hi, as_uint8(q7)), q > 7);
#endif
}
/* Tap values from window entry q of the seven component windows. */
inline Tap window_tap(Window px, Window py, Window pz, Window pt, Window nx, Window ny, Window nz, VI q) {
    Tap s;
    s.p = v3(window_pick(px, q), window_pick(py, q), window_pick(pz, q));
    s.t = window_pick(pt, q);
    s.n = v3(window_pick(nx, q), window_pick(ny, q), window_pick(nz, q));
    return s;
}
#endif

/* One tap of the 2x2 from its values s, with spatial weight ws; in: the lanes whose tap lies inside the
 * low-resolution image; q: the tap's index (the sample's, or its window entry), kept for the planes' reads. A
 * tap outside the image or on a missed sample gets weight 0 and index 0 and is not counted (a 0 added changes
 * no sum). */
inline void packet_tap(Tap s, VI in, VI q, VF ws, V3 p, V3 nrm, float inv_ds, int npow, VF *w, VI *idx, VF *wsum,
                       VF *best, VI *best_i, VI *cnt) {
    const VI ok = in & (s.t >= 0.0f);
    const VF plane = vabs(v3_dot(nrm, v3_sub(s.p, p)));
    const VF nd = v3_dot(nrm, s.n);
    const VF ndot = select(VF_(0.0f), nd, nd > 0.0f);
    const VF g = plane * inv_ds;
    VF nw = VF_(1.0f);
    for (int e = 0; e < npow; ++e) nw *= ndot;
    const VF wk = ws * (nw / (1.0f + g * g * (1.0f + 0.5f * g * g)));
    const VI closer = ok & (plane < *best);
    *best = select(*best, plane, closer);
    *best_i = select(*best_i, q, closer);
    *w = select(VF_(0.0f), wk, ok);
    *idx = select(VI_(0), q, ok);
    *wsum += *w;
    *cnt += select(VI_(0), VI_(1), ok);
}

/* One factor set at divisor div over the packet's pixels (lanes clamped to the image as (xc, yc); hit: the
 * lanes whose pixel is inside and was hit; p, nrm: each pixel's point and normal): its 2x2 taps from the set's
 * low-resolution samples (spos, snrm; lw x lh of them), their weights, and every plane of (lo, planes, out)
 * and of (lo2, planes2, out2) (the same weights), as upsample.cl's upsample_bilateral_px.
 *
 * A packet's taps lie in a 4x4 window of samples (its 4 columns of pixels span at most 3 samples at divisors
 * >= 2, and so do its rows): where that window is inside the image, each component and plane is read once per
 * packet as a window, and each lane picks its taps from it (shuffle), in place of a load per lane and tap; at
 * the image's borders the taps are read per lane. Both read the same values, so give the same bytes. */
inline void bilateral_set(int bx, int by, int width, int height, VI xc, VI yc, VI hit, V3 p, V3 nrm,
                          float inv_ds, int npow, int lw, int lh, int div, __global const float *spos,
                          __global const float *snrm, __global const float *wtab, __global const uchar *lo,
                          int planes, __global uchar *out, __global const uchar *lo2, int planes2,
                          __global uchar *out2) {
    const size_t full = (size_t)width * height, low = (size_t)lw * lh;
    VF wx0, wx1, wy0, wy1;
    for (int l = 0; l < PW; ++l) {
        const int mx = LANEI(xc, l) % div, my = LANEI(yc, l) % div;
        LANE(wx0, l) = wtab[mx];
        LANE(wx1, l) = wtab[div + mx];
        LANE(wy0, l) = wtab[my];
        LANE(wy1, l) = wtab[div + my];
    }

    /* The pixel in low-resolution coordinates (sample i sits at full-resolution x = i * div + div / 2),
     * floored without the call: u, v >= -1/2, so the truncation is off by one only below 0. */
    const VF u = (VI_TO_VF(xc) - (float)(div / 2)) / (float)div;
    const VF v = (VI_TO_VF(yc) - (float)(div / 2)) / (float)div;
    const VI tu = VF_TO_VI(u), tv = VF_TO_VI(v);
    const VI i0 = select(tu, tu - 1, VI_TO_VF(tu) > u), j0 = select(tv, tv - 1, VI_TO_VF(tv) > v);
#if SAMPLES_SOA
    /* Lane 0 is the packet's top-left pixel: its i0 and j0 are the least. */
    const int i_lo = LANEI(i0, 0), j_lo = LANEI(j0, 0);
    const int windowed = i_lo >= 0 && j_lo >= 0 && i_lo + 3 < lw && j_lo + 3 < lh;
#endif

    VF best = VF_(MAXFLOAT), wsum = VF_(0.0f), w0, w1, w2, w3;
    VI best_i = VI_(-1), cnt = VI_(0), k0, k1, k2, k3;
    const VF ws0 = wx0 * wy0, ws1 = wx1 * wy0, ws2 = wx0 * wy1, ws3 = wx1 * wy1;
#if SAMPLES_SOA
    if (windowed) {
        const VI q = (j0 - j_lo) * 4 + (i0 - i_lo); /* tap (i0, j0); the others are q + 1, q + 4, q + 5 */
        const Window px = window_f(spos, lw, i_lo, j_lo), py = window_f(spos + low, lw, i_lo, j_lo);
        const Window pz = window_f(spos + 2 * low, lw, i_lo, j_lo), pt = window_f(spos + 3 * low, lw, i_lo, j_lo);
        const Window nx = window_f(snrm, lw, i_lo, j_lo), ny = window_f(snrm + low, lw, i_lo, j_lo);
        const Window nz = window_f(snrm + 2 * low, lw, i_lo, j_lo);
        const VI all = VI_(MASK_ALL);
#define WTAP(qc) window_tap(px, py, pz, pt, nx, ny, nz, qc)
        packet_tap(WTAP(q), all, q, ws0, p, nrm, inv_ds, npow, &w0, &k0, &wsum, &best, &best_i, &cnt);
        packet_tap(WTAP(q + 1), all, q + 1, ws1, p, nrm, inv_ds, npow, &w1, &k1, &wsum, &best, &best_i, &cnt);
        packet_tap(WTAP(q + 4), all, q + 4, ws2, p, nrm, inv_ds, npow, &w2, &k2, &wsum, &best, &best_i, &cnt);
        packet_tap(WTAP(q + 5), all, q + 5, ws3, p, nrm, inv_ds, npow, &w3, &k3, &wsum, &best, &best_i, &cnt);
#undef WTAP
    } else
#endif
    {
        const VI i1 = i0 + 1, j1 = j0 + 1;
        const VI in_i0 = (i0 >= 0) & (i0 < lw), in_i1 = (i1 >= 0) & (i1 < lw);
        const VI in_j0 = (j0 >= 0) & (j0 < lh), in_j1 = (j1 >= 0) & (j1 < lh);
        const VI in0 = in_i0 & in_j0, in1 = in_i1 & in_j0, in2 = in_i0 & in_j1, in3 = in_i1 & in_j1;
        const VI q0 = select(VI_(0), j0 * lw + i0, in0), q1 = select(VI_(0), j0 * lw + i1, in1);
        const VI q2 = select(VI_(0), j1 * lw + i0, in2), q3 = select(VI_(0), j1 * lw + i1, in3);
#define GTAP(qc) tap_gather(qc, spos, snrm, low)
        packet_tap(GTAP(q0), in0, q0, ws0, p, nrm, inv_ds, npow, &w0, &k0, &wsum, &best, &best_i, &cnt);
        packet_tap(GTAP(q1), in1, q1, ws1, p, nrm, inv_ds, npow, &w1, &k1, &wsum, &best, &best_i, &cnt);
        packet_tap(GTAP(q2), in2, q2, ws2, p, nrm, inv_ds, npow, &w2, &k2, &wsum, &best, &best_i, &cnt);
        packet_tap(GTAP(q3), in3, q3, ws3, p, nrm, inv_ds, npow, &w3, &k3, &wsum, &best, &best_i, &cnt);
#undef GTAP
    }
    /* No tap has weight: the one nearest the tangent plane alone, if any. */
    const VI none = !(wsum > 1e-12f);
    cnt = select(cnt, select(VI_(0), VI_(1), best_i >= 0), none);
    w0 = select(w0, VF_(1.0f), none);
    k0 = select(k0, select(VI_(0), best_i, best_i >= 0), none);
    w1 = select(w1, VF_(0.0f), none);
    w2 = select(w2, VF_(0.0f), none);
    w3 = select(w3, VF_(0.0f), none);
    k1 = select(k1, VI_(0), none);
    k2 = select(k2, VI_(0), none);
    k3 = select(k3, VI_(0), none);
    wsum = select(wsum, VF_(1.0f), none);
    const VF inv = 1.0f / wsum;

    /* Both plane sets (upsample.cl PLANE_IN, PLANE_OUT): the weights above serve every plane. */
    for (int c = 0; c < planes + planes2; ++c) {
        __global const uchar *src = c < planes ? lo + (size_t)c * low : lo2 + (size_t)(c - planes) * low;
        __global uchar *dst = c < planes ? out + (size_t)c * full : out2 + (size_t)(c - planes) * full;
        VF s0, s1, s2, s3;
#if SAMPLES_SOA
        if (windowed) {
            const Window f = window_u8(src, lw, i_lo, j_lo);
            s0 = window_pick(f, k0);
            s1 = window_pick(f, k1);
            s2 = window_pick(f, k2);
            s3 = window_pick(f, k3);
        } else
#endif
        {
            for (int l = 0; l < PW; ++l) {
                LANE(s0, l) = (float)src[LANEI(k0, l)];
                LANE(s1, l) = (float)src[LANEI(k1, l)];
                LANE(s2, l) = (float)src[LANEI(k2, l)];
                LANE(s3, l) = (float)src[LANEI(k3, l)];
            }
        }
        VF acc = VF_(0.0f);
        acc += w0 * s0;
        acc += w1 * s1;
        acc += w2 * s2;
        acc += w3 * s3;
        VF q = acc * inv + 0.5f;
        q = select(q, VF_(0.0f), q < 0.0f);
        q = select(q, VF_(255.0f), q > 255.0f);
        q = select(VF_(255.0f), q, hit & (cnt > 0));
        for (int l = 0; l < PW; ++l) {
            const int x = bx + l % TILE_W, y = by + l / TILE_W;
            if (x < width && y < height) dst[(size_t)y * width + x] = (uchar)LANE(q, l);
        }
    }
}

/* 255 in every plane of (out, planes) and (out2, planes2) at the packet's pixels inside the image. */
inline void set_fill_lit(int bx, int by, int width, int height, __global uchar *out, int planes,
                         __global uchar *out2, int planes2) {
    const size_t full = (size_t)width * height;
    for (int c = 0; c < planes + planes2; ++c) {
        __global uchar *dst = c < planes ? out + (size_t)c * full : out2 + (size_t)(c - planes) * full;
        for (int l = 0; l < PW; ++l) {
            const int x = bx + l % TILE_W, y = by + l / TILE_W;
            if (x < width && y < height) dst[(size_t)y * width + x] = 255;
        }
    }
}

/* up_p: x depth_sigma (scene units), y normal power (integer), z unused here (the spatial weights are wtab),
 * w 1 to skip the weights of a set whose taps are all lit (up_samples.h up_all_lit; the same bytes), 0 to weigh every
 * packet (the tests' and benchmarks' other side).
 * Set A: divisor div (lw x lh samples spos, snrm; weights wtab), its planes lo -> out and lo2 -> out2. Set B
 * (planes_b > 0; none when 0): another divisor's (the shadow planes at 2 and AO at 4, the defaults), with its
 * own samples and weights: the pixel's depth, normal and point are read and computed once for both, where two
 * launches would each do so (hostsched/stages/upsample.py). */
__kernel void upsample_bilateral(int width, int height, int lw, int lh, int div, float4 up_p, float4 right,
                                 float4 up, float4 fwd, float4 jit, __global const float *depth,
                                 __global const uint *normal, __global const uchar *lo, int planes,
                                 __global const float *spos, __global const float *snrm,
                                 __global const float *wtab, __global uchar *out, __global const uchar *lo2,
                                 int planes2, __global uchar *out2, int lw_b, int lh_b, int div_b,
                                 __global const uchar *lo_b, int planes_b, __global const float *spos_b,
                                 __global const float *snrm_b, __global const float *wtab_b,
                                 __global uchar *out_b) {
    const int bx = (int)get_global_id(0) * TILE_W;
    const int by = (int)get_global_id(1) * TILE_H;
    if (bx >= width || by >= height) return; /* padding: no pixel to write */
    /* Where a set's taps are all lit (most of the room's shadow and AO packets), its bytes are 255 without the
     * weights; where both sets' are, the pixels' depth and normal are not even read. */
    const int skip = up_p.w != 0.0f;
    const int x0 = bx, x1 = min(bx + TILE_W - 1, width - 1), y0 = by, y1 = min(by + TILE_H - 1, height - 1);
    const int lit_a = skip && up_all_lit(x0, x1, y0, y1, lw, lh, div, lo, planes, lo2, planes2);
    const int lit_b = planes_b > 0 && skip && up_all_lit(x0, x1, y0, y1, lw_b, lh_b, div_b, lo_b, planes_b, lo_b, 0);
    if (lit_a) set_fill_lit(bx, by, width, height, out, planes, out2, planes2);
    if (lit_b) set_fill_lit(bx, by, width, height, out_b, planes_b, out_b, 0);
    if (lit_a && (lit_b || planes_b <= 0)) return;
    const VI lx = VI_(bx) + (LANE_IDS % TILE_W);
    const VI ly = VI_(by) + (LANE_IDS / TILE_W);
    const VI inside = (lx < width) & (ly < height);

    VF t = VF_(-1.0f);
    VI raw = VI_(0);
    for (int l = 0; l < PW; ++l) {
        const int x = bx + l % TILE_W, y = by + l / TILE_W;
        const int xc = x < width ? x : width - 1, yc = y < height ? y : height - 1;
        const int o = yc * width + xc;
        LANE(t, l) = LANEI(inside, l) ? depth[o] : -1.0f;
        LANEI(raw, l) = (int)normal[o];
    }
    const VI hit = inside & (t >= 0.0f);
    const VI xc = select(lx, VI_(width - 1), lx >= width), yc = select(ly, VI_(height - 1), ly >= height);

    /* gbuffer.h oct_decode, per lane in vector form: the halves sign-extended by shifts. */
    const VF ex = VI_TO_VF((raw << 16) >> 16) / 32767.0f, ey = VI_TO_VF(raw >> 16) / 32767.0f;
    V3 nrm = v3(ex, ey, 1.0f - vabs(ex) - vabs(ey));
    const VI fold = nrm.z < 0.0f;
    nrm.x = select(nrm.x, (1.0f - vabs(ey)) * select(VF_(1.0f), VF_(-1.0f), ex < 0.0f), fold);
    nrm.y = select(nrm.y, (1.0f - vabs(ex)) * select(VF_(1.0f), VF_(-1.0f), ey < 0.0f), fold);
    nrm = v3_scale(nrm, 1.0f / vsqrt(vmax(v3_dot(nrm, nrm), VF_(1e-30f))));

    /* The pixel's camera-relative point, with upsample.cl up_ray's normalization. */
    const VF sx = (VI_TO_VF(lx) + 0.5f + jit.x) * (2.0f / (float)width) - 1.0f;
    const VF sy = 1.0f - (VI_TO_VF(ly) + 0.5f + jit.y) * (2.0f / (float)height);
    const V3 r = v3(fwd.x + sx * right.x + sy * up.x, fwd.y + sx * right.y + sy * up.y,
                    fwd.z + sx * right.z + sy * up.z);
    /* (r * inv) * t, in up_ray's order: r * (inv * t) rounds differently and moved a factor by 1 now and then. */
    const V3 p = v3_scale(v3_scale(r, 1.0f / vsqrt(vmax(v3_dot(r, r), VF_(1e-30f)))), t);

    const float inv_ds = 1.0f / up_p.x;
    const int npow = (int)up_p.y;
    if (!lit_a)
        bilateral_set(bx, by, width, height, xc, yc, hit, p, nrm, inv_ds, npow, lw, lh, div, spos, snrm, wtab, lo,
                      planes, out, lo2, planes2, out2);
    if (planes_b > 0 && !lit_b)
        bilateral_set(bx, by, width, height, xc, yc, hit, p, nrm, inv_ds, npow, lw_b, lh_b, div_b, spos_b, snrm_b,
                      wtab_b, lo_b, planes_b, out_b, lo_b, 0, out_b);
}
