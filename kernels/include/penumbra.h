/* penumbra.h: the shadow ray's step and the visible fraction of a sphere light, shared by shadow.cl and
 * naive.cl (float64 twin: tests/stages/effects_ref.py shadow_twin).
 *
 * A light of radius R whose centre lies at distance L from the ray's start subtends the angular radius
 * a = R / L (at most 1), floored at sp.x of the kernels (hostsched/stages/shadow.py LEAST_ANGLE, 1e-4): a
 * light of radius 0 casts a hard shadow.
 *
 * A sample at distance s along the ray toward the light's centre, whose scene distance is h, puts the edge of
 * what blocks at the angle h / s from the ray, x = h / (a s) light radii from the light's centre (negative
 * inside the blocker). The ray keeps the least x, and the factor is the fraction of a disc that a straight
 * edge x radii from its centre leaves uncovered,
 *     f(x) = 1/2 + (x sqrt(1 - x^2) + asin x) / pi,   x clamped to [-1, 1]
 * (1 lit, 0 umbra): so the penumbra spans the angles -a to a around the geometric shadow line of the light's
 * centre, the umbra and penumbra of similar triangles (tests/stages/test_penumbra.py renders them).
 *
 * Chosen by float64 twins (python -m perf.penumbra: mean error of the visible fraction over the penumbra
 * against the exact one, sphere blocker r 0.5 at height 1.5 under lights R 0.6 and 1.0, and a straight box
 * edge): this form 0.0185 / 0.046 (sphere) and 0.0086 / 0.0175 (box); the same x through smoothstep(-1, 1, x)
 * 0.028 / 0.040 and 0.024 / 0.030 (higher p99 on three of the four); I. Quilez's min(k h / s) with k = L / R,
 * which sees only the outer half (x >= 0) and puts the whole penumbra outside the shadow line, 0.26-0.34.
 * With x from the exact closest approach the sphere's errors are the same (0.0182 / 0.046): what is left is
 * the straight-edge model against a round blocker, not the march.
 *
 * Steps: the sphere-tracing step h, but at least PENUMBRA_MIN_STEP * a * s, so that a ray creeping along a
 * surface crosses into it and measures how deep it passes, down to the depth a s where the light is hidden
 * (x = -1: the ray stops). 0.25, measured on the same twins: on the box edge 0.5 and 1.0 give 1.15-1.2x
 * and 1.35-1.45x its error, 0.125 5-6 % less for 18-20 % more steps (on the sphere, where the model itself
 * errs, 1.0 happens to give less: 0.014 / 0.038). S. Aaltonen's closest-approach estimate (GDC 2018: the
 * intersection circle of the last two distance spheres) with a least step gives 0.036 / 0.062 on the sphere
 * and 0.021 / 0.016 on the box (0.0086 / 0.0175 without): worse on three of the four, so samples are taken
 * as they are.
 *
 * Samples at the step clamp (clamp_h: open air, or a culled object farther than the clamp) say only that
 * nothing is nearer than the clamp and count as lit, which they are for every light up to the margin's
 * angle (shadow.py MARGIN), and which keeps light culling lossless. A blocker thinner than a * s along the
 * ray is never crossed to x = -1 (a wall of thickness w gives x >= -w / (2 a s)): d / s estimators let part
 * of a large light through thin blockers.
 *
 * Needs: platform.h.
 */
#ifndef CLSDF_PENUMBRA_H
#define CLSDF_PENUMBRA_H

#define PENUMBRA_MIN_STEP 0.25f

/* One sample h (already clamped to clamp_h) at the ray's distance *s: updates the least offset *res and the
 * distance, and clears *run where the light is hidden or reached. min_step is PENUMBRA_MIN_STEP * a. */
inline void penumbra_step(VF h, VF clamp_h, VF inv_a, VF min_step, VF dist, VF *res, VF *s, VI *run) {
    VF x = h * inv_a / vmax(*s, VF_(1e-30f));
    x = select(x, VF_(-1.0f), (h <= 0.0f) & (*s <= 0.0f)); /* starts inside: nothing to march */
    x = select(x, VF_(1.0f), h >= clamp_h);
    *res = select(*res, vmin(*res, x), *run);
    *s = select(*s, *s + vmax(h, min_step * *s), *run);
    *run &= (*res > -1.0f) & (*s < dist);
}

/* The visible fraction of a disc cut by a straight edge x radii from its centre. asin by Abramowitz and Stegun
 * 4.4.45 (error at most 5e-5 rad, 1.6e-5 of the fraction): inline on every lane, where the built-in asin is a
 * call per lane on the PoCL wheel. */
inline VF penumbra_cover_v(VF x) {
    const VF c = vclamp(x, -1.0f, 1.0f);
    const VF a = vabs(c);
    const VF p = ((-0.0187293f * a + 0.0742610f) * a - 0.2121144f) * a + 1.5707288f;
    const VF as = 1.57079633f - vsqrt(1.0f - a) * p; /* asin |c| */
    const VF s = select(as, -as, c < 0.0f);
    return vclamp(0.5f + (c * vsqrt(1.0f - c * c) + s) * 0.318309886f, 0.0f, 1.0f);
}

#endif
