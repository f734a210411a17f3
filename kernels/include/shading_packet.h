/* shading_packet.h: shading.h's helpers over packets (shade_packet.cl), each the same formula in the same order
 * as its scalar twin so that both forms round alike: exp2, log2 and powr as scalar_math.h's polynomials, the
 * unit vector of s_norm, the sky of sky_color.
 *
 * Needs: PW, CLSDF_BUILTINS (platform.h, scalar_math.h before it).
 */
#ifndef CLSDF_SHADING_PACKET_H
#define CLSDF_SHADING_PACKET_H

/* scalar_math.h s_exp2p over a packet. */
inline VF v_exp2p(VF x) {
    const VF xc = vclamp(x, -126.0f, 126.0f);
    const VF r = xc + EXP2_MAGIC;
    const VF f = xc - (r - EXP2_MAGIC);
    const VF y = (1.0f + EXP2_P(f)) * AS_VF((AS_VI(r) - as_int(EXP2_MAGIC) + 127) << 23);
    return select(y, VF_(0.0f), x < -126.0f);
}
/* scalar_math.h s_log2p over a packet. */
inline VF v_log2p(VF x) {
    const VI b = AS_VI(x);
    const VF m0 = AS_VF((b & 0x007fffff) | 0x3f000000);
    const VI lo = m0 < 0.70710678f;
    const VI e = ((b >> 23) & 0xff) - 126 - (lo & 1);
    const VF m = select(m0, m0 + m0, lo) - 1.0f;
    const VF z = m * m;
    return (m + (LN1P_Q(m) * m * z - 0.5f * z)) * 1.44269504088896f + VI_TO_VF(e);
}
/* scalar_math.h s_powr over a packet, the exponent e per lane. */
inline VF v_powr(VF x, VF e) {
    return select(select(VF_(0.0f), VF_(1.0f), e == 0.0f), v_exp2p(e * v_log2p(x)), x > 0.0f);
}
/* scalar_math.h s_norm over a packet (a zero vector stays zero). */
inline V3 v3_snorm(V3 a) { return v3_scale(a, 1.0f / vsqrt(vmax(v3_dot(a, a), VF_(1e-30f)))); }

/* shading.h sky_color over a packet. */
inline V3 v_sky(V3 d, float4 zen, float4 hor, float4 gnd) {
    const VI up = d.y >= 0.0f;
    const VF s = vsqrt(select(-d.y, d.y, up));
    return v3(hor.x + (select(VF_(gnd.x), VF_(zen.x), up) - hor.x) * s,
              hor.y + (select(VF_(gnd.y), VF_(zen.y), up) - hor.y) * s,
              hor.z + (select(VF_(gnd.z), VF_(zen.z), up) - hor.z) * s);
}

#endif
