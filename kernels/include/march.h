/* march.h: the sphere-tracing step of every primary tracer (trace.cl, naive.cl, trace_box.cl), written once.
 *
 * A March holds one packet's ray state; march_step takes the distance sampled at each lane's point and moves
 * the state one step. The caller evaluates the scene at dir * m.t for every lane that is marching or refining
 * (and anything else it samples in the same loop: normals), so the scene keeps one call site per kernel.
 *
 * The march: a ray hits when d < eps_hit * t (or d <= 0: an overshoot, or the eye inside a solid); it leaves
 * at t >= t_lim; out of steps, it keeps its best candidate (smallest |d|/t) when that ratio is below eps_fb.
 * With RELAX, Keinert et al.'s enhanced sphere tracing: step omega * d, and when two consecutive spheres fail
 * to overlap, go back and continue with omega = 1: the plain step from the last point, whose distance is known,
 * so that point is not sampled again (fast's trace 0.94-0.97x on Intel, 0.96-0.99x on PoCL; perf/README.md,
 * "Session 15"). World-field steps (wl: a lower bound of the distance, from
 * world_field.h) only advance t: never a hit, a candidate, relaxed or undone.
 *
 * Hit refinement (refine > 0): the hit test stops short of the surface by about d / cos(angle to the normal).
 * The march's last two samples give the rate s at which the distance falls along the ray, and the secant's
 * root t + d / s lies on the surface for a plane at any angle (and inside the overshoot's bracket when d < 0).
 * s is clamped to [1 / MARCH_REACH, 1]: never a step shorter than d (an exact distance falls at most at rate
 * 1), never more than MARCH_REACH * |d| (a grazing ray's flat slope says little about a curved surface).
 * refine = 1 takes that root from the march's own samples (no extra evaluation); refine = n > 1 then samples
 * the estimate n - 1 times, each followed by a secant step over the last two samples, and goes back to the
 * previous estimate when a sample is no nearer the surface than the one before (a silhouette's grazing ray).
 * With trace.zone, rays at analytic objects start refining a little before the band (MARCH_ZONE).
 * Fallback hits (out of steps) are not refined: their two samples need not bracket anything. Samples count
 * as steps (the steps AOV), within max_steps.
 *
 * The hit band eps_hit is per lane: the caller's march_band gives the mesh band (trace.mesh_epsilon, at most
 * trace.hit_epsilon) where the sample's nearest object is a whole mesh field (mesh_objects.h Instance.whole).
 * Grazing rays stop within the band of a mesh's silhouette, where pass-by (off at mesh fields) does not move
 * them: a narrow band is what puts a mesh's hits within a cell of its surface. A field that lost a thin part
 * keeps the wide band, whose dips below it are what shows that part.
 *
 * Needs: PW, RELAX, ID_BITS (ID_NONE from gbuffer.h).
 */
#ifndef CLSDF_MARCH_H
#define CLSDF_MARCH_H

/* The kernels' refine argument: the sample count in the low 8 bits (trace.refine); bit 8 set where a ray found
 * passing a surface by may march on when its nearest object at that sample is analytic, bit 9 whatever the
 * object (trace.pass_by: auto sets bit 8 alone, on both). A thin part of a mesh field has distances that need
 * not reach zero and would be passed by too, so by default only analytic objects are. */
#define MARCH_SAMPLES(arg) ((arg) & 255)
/* ... and in bits 16-23 the cosine of trace.check_angle in 255ths (0: off). A hit whose distance fell at least
 * that much per unit t over the march's last step met a face at that angle or nearer its normal: the secant's
 * root is kept without the check sample, which costs the packet an iteration whenever its last lane to hit
 * takes it. Lossy: a ray heading straight at an edge or a corner and passing it by falls as fast (the
 * distance to a line), and keeps the edge's hit; on a curved surface the secant over a whole step stops short.
 * The room at 640x360 on Intel, against refine 0 in one run: frame 1.069x -> 1.044x at 65 degrees, wrong IDs
 * 0.36 -> 0.43 % (refine 0: 1.25 %), depth p99 0.18 -> 0.25 px; perf/README.md, "Session 17". 0 (off) is
 * the default. */
#define MARCH_FACE_COS(arg) (((arg) >> 16) & 255)
/* ... and in bits 24-29 the zone (trace.zone) in quarters of the hit band (0: off). */
#define MARCH_ZONE(arg) ((float)(((arg) >> 24) & 63) * 0.25f)

/* The farthest refinement step, in units of the remaining distance |d|. */
#define MARCH_REACH 64.0f
/* ... and of the last one, which no sample checks: on a curved surface the secant's root leaves it. */
#define MARCH_REACH_LAST 4.0f
/* Refinement stops once |d| is below this fraction of the hit band; a ray passing a surface by marches on with
 * its hit test this much tighter until it leaves the band. */
#define MARCH_FINE 0.25f
/* The zone (trace.zone, MARCH_ZONE; off by default): with refinement samples (refine > 1), a ray whose distance
 * falls and lies within that many hit bands, where the nearest object is analytic and pass-by is on for it,
 * stops marching and refines from there: a soft hit. The plain march would have taken a few more shrinking
 * steps to reach the band, and a grazing ray many (the packet's last lanes are mostly grazing ones); the
 * secant takes one. A soft hit is a hit only once a sample converges (|d| below MARCH_FINE times the band) or
 * brackets the surface. A sample no nearer than the last, or samples run out short of the surface, send the
 * ray on from t_safe, as the plain march would have gone on, with no zone until its next hit (MARCH_NOZONE); so
 * does a root beyond t_lim (the far plane, a box's exit). Lossy where the secant's step, longer than d,
 * crosses a thin object in front of the surface it aims at (the room's floor behind the foot of a mesh), and
 * at silhouettes. A soft hit's samples must each close most of the distance (MARCH_SHRINK), and its first step
 * goes at most MARCH_REACH_SOFT * d: a secant that crossed a pillar once landed beyond it nearer nothing.
 * The room at 640x360 at 2, against refine 0 on the same renderers (medians of four runs): trace 1.19x ->
 * 1.18x on Intel, 1.18x -> 1.14x on PoCL; frame 1.096x -> 1.077x, 1.092x -> 1.062x; perf/README.md,
 * "Session 20". */

/* March.nref: the refinement samples left in the low 8 bits; MARCH_SOFT set for a soft hit, MARCH_NOZONE for a
 * ray sent on from one (cleared at its next hit). */
#define MARCH_SOFT 256
#define MARCH_NOZONE 512
/* A soft hit's sample is no nearer unless its |d| is below this fraction of the last one's. */
#define MARCH_SHRINK 0.25f
/* ... and its first step goes at most this many times d (a sphere step goes 1). */
#define MARCH_REACH_SOFT 16.0f

typedef struct {
    VF t;        /* each lane's current t (the hit's, once it hits) */
    VI marching; /* lanes still marching */
    VI refining; /* hit lanes taking refinement samples */
    VI hit;      /* lanes that hit (refining or done) */
    VI nsteps;   /* march steps and refinement samples */
    VI id;       /* the hit's object ID */
    VF best_t, best_d; /* the best candidate's t and |d| (smallest |d| / t, compared without dividing) */
    VI best_id;
    VF pt, pd; /* the previous sample (t, d): the secant's other end; pt == t means none */
    VI nref;   /* refinement samples left, MARCH_SOFT, MARCH_NOZONE */
    VF es;      /* the hit test's scale: 1, or MARCH_FINE once the ray passed a surface by */
#if RELAX
    VF omega, prev_r, prev_step;
#endif
} March;

inline March march_begin(VF t0, VI marching, float omega) {
    March m;
    m.t = t0;
    m.marching = marching;
    m.refining = VI_(0);
    m.hit = VI_(0);
    m.nsteps = VI_(0);
    m.id = VI_(ID_NONE);
    m.best_t = VF_(1.0f);
    m.best_d = VF_(MAXFLOAT);
    m.best_id = VI_(ID_NONE);
    m.pt = t0;
    m.pd = VF_(0.0f);
    m.nref = VI_(0);
    m.es = VF_(1.0f);
#if RELAX
    m.omega = VF_(omega);
    m.prev_r = VF_(0.0f);
    m.prev_step = VF_(0.0f);
#endif
    return m;
}

/* The secant's root t + d / s, s the rate at which the distance falls along the ray between (pt, pd) and
 * (t, d), clamped to [1 / reach, 1] (1 when none is known: the same t, or a distance that does not fall):
 * the step d * dt / (pd - d), within [d, reach * d]. Never below 0. One division, where 1 / s and then d / s
 * took two: this runs in every loop iteration in which some lane of the packet hits (the room's balanced
 * trace 0.963-0.973x on Intel, 0.963x on PoCL; perf/README.md, "Session 16"). */
inline VF march_secant(VF pt, VF pd, VF t, VF d, float reach) {
    const VF dt = t - pt, fall = pd - d;
    const VI known = dt * fall > 0.0f;
    const VF q = vclamp(select(VF_(1.0f), dt / select(VF_(1.0f), fall, known), known), 1.0f, reach);
    return vmax(t + d * q, VF_(0.0f));
}

/* Each lane's hit band: eps_mesh where wh (the nearest object a whole mesh field), else eps_hit. A blend, not
 * a select of two splats: Oclgrind 21.10's uninitialized-value check crashes on that select (a segfault in
 * Uninitialized::instructionExecuted at packets 8 and 16). */
inline VF march_band(VI wh, float eps_hit, float eps_mesh) {
    return VF_(eps_hit) + (eps_mesh - eps_hit) * VI_TO_VF(wh & 1);
}

/* One step of every lane. d, did: the distance and object ID at dir * m->t (read only on marching and refining
 * lanes); an: the lanes whose nearest object there is analytic (for pass-by); wl: marching lanes whose d is a
 * world-field step (or another lower bound); eps_hit: each lane's hit band there (march_band); t_lim: where a
 * ray leaves (far plane, box exit).
 * Returns the lanes whose t became final in this step (hits, refined): the caller samples their normals. */
inline VI march_step(March *m, VF d, VI did, VI an, VI wl, VF eps_hit, float eps_fb, VF t_lim, int max_steps,
                     int refine_arg) {
    const int refine = MARCH_SAMPLES(refine_arg);
    const VF ad = vabs(d);
    const VI pass_by = ((refine_arg >> 9) & 1) ? VI_(MASK_ALL) : (((refine_arg >> 8) & 1) ? an : VI_(0));

    /* Refinement samples: keep going while each sample is nearer the surface than the last. A sample that
     * is farther out than an outside one before it, and outside the tighter hit band below, shows the ray
     * passing the surface by (a grazing ray that the hit test stopped within eps_hit of a silhouette or an
     * edge): the lane marches on, from the sample when the two spheres cover the segment between them
     * (nothing was crossed), else from the last safe step, with a hit test MARCH_FINE times tighter until
     * it leaves the band (so a sample at the float noise of a surface never resumes, and the band a resumed
     * ray hits in is the band it resumes outside). Out of steps, it keeps the hit. Only with pass-by on for
     * the lane's nearest object (MARCH_SAMPLES): a thin part of a mesh field, whose distance need not reach
     * zero, looks the same. */
    const VI r = m->refining;
    VI resume = VI_(0), done_r = VI_(0);
    /* Most steps of most packets have no lane refining: skip the block, which is then a no-op, whole. */
    VI resume_soft = VI_(0);
    if (VANY(r)) {
        const VI soft = r & ((m->nref & MARCH_SOFT) != 0);
        const VI converged = ad < eps_hit * MARCH_FINE * m->t;
        /* A soft hit's sample must also close three quarters of the distance (MARCH_SHRINK): its secant steps
         * past d, and one that crossed a surface lands beyond it at a distance that need not grow. */
        const VI worse = r & ((ad >= vabs(m->pd)) | (soft & !converged & (ad >= MARCH_SHRINK * vabs(m->pd))));
        const VI steps_left = m->nsteps + 2 <= max_steps;
        const VI outside = (m->pd > 0.0f) & (d >= eps_hit * MARCH_FINE * m->t);
        resume = pass_by & worse & outside & steps_left;
        VI done = r & (worse | converged | ((m->nref & 255) <= 1) | (m->nsteps + 1 >= max_steps));
        /* A soft hit (MARCH_ZONE) is sent on when its sample is no nearer, or when its samples run out outside
         * the surface and not converged; inside it at a worse sample, it takes the bracket's regula falsi root. */
        resume_soft = soft & steps_left & ((worse & outside) | (done & !worse & !converged & (d > 0.0f)));
        const VI bracket = soft & worse & (d < 0.0f) & (m->pd > 0.0f);
        resume |= resume_soft;
        VI done_r0 = done & !resume;
        const VF t_safe = select(m->pt + m->pd, m->t, m->pd + d > vabs(m->t - m->pt));
        /* A step that no sample will check (the last) goes at most MARCH_REACH_LAST * |d|. */
        const VF tv = march_secant(m->pt, m->pd, m->t, d, MARCH_REACH);
        const VF tl = march_secant(m->pt, m->pd, m->t, d, MARCH_REACH_LAST);
        VF tn = select(select(tv, tl, done_r0), m->pt, worse);
        tn = select(tn, m->pt + (m->t - m->pt) * (m->pd / (m->pd - d)), bracket);
        /* A soft hit whose secant aims beyond t_lim is sent on too: the march finds what lies before it (a
         * far wall past a grazing ray's flat secant), or leaves. Out of steps, it is a miss. */
        const VI beyond = soft & !resume & (tn >= t_lim);
        const VI leave = beyond & !steps_left;
        resume_soft |= beyond & steps_left;
        resume |= resume_soft;
        done_r0 &= !beyond;
        done_r = done_r0;
        tn = select(tn, t_safe, resume);
        m->pt = select(m->pt, select(m->t, tn, resume), r & (!worse | resume));
        m->pd = select(m->pd, d, r & !worse);
        m->id = select(m->id, did, r & !worse & !resume & (did != ID_NONE)); /* nearest the accepted sample */
        m->t = select(m->t, tn, r);
        m->nref = select(m->nref, m->nref - 1, r);
        m->nref = select(m->nref, m->nref | MARCH_NOZONE, resume_soft);
        m->nsteps += select(VI_(0), VI_(1), r);
        m->refining &= !(done_r0 | resume | leave);
        m->hit &= !(resume | leave);
        m->es = select(m->es, VF_(MARCH_FINE), resume & !resume_soft);
#if RELAX
        m->prev_step = select(m->prev_step, VF_(0.0f), resume); /* t_safe is no relaxed step's end */
#endif
    }

    /* The march. */
    m->nsteps += select(VI_(0), VI_(1), m->marching);
#if RELAX
    /* The previous over-relaxed step left the union of the two unbounding spheres: undo it. */
    const VI fail = m->marching & !wl & (m->omega > 1.0f) & (ad + m->prev_r < m->prev_step);
    m->t = select(m->t, m->pt + m->prev_r, fail); /* pt: the step's start, whose distance prev_r is known */
    m->omega = select(m->omega, VF_(1.0f), fail);
    const VI ok = m->marching & !wl & !fail;
#else
    const VI ok = m->marching & !wl;
    const VI fail = VI_(0);
#endif
    /* d <= 0 as well: at t = 0 (the eye on a surface) d = 0 is not below eps_hit * t, the step is 0 and the
     * ray would spin through every step before the fallback kept the same t = 0. */
    const VF band = eps_hit * m->t;
    const VI in_band = ok & ((d < band * m->es) | (d <= 0.0f));
    /* The zone (MARCH_ZONE), at analytic objects with pass-by on. A ray that passed a surface by moves away
     * from it (its d grows), so it does not stop there again. */
    VI hnow = in_band;
    if (refine > 1 && MARCH_ZONE(refine_arg) > 0.0f)
        hnow |= ok & pass_by & an & (d < m->pd) & (d < band * MARCH_ZONE(refine_arg)) &
                ((m->nref & MARCH_NOZONE) == 0);
    const VI better = ok & (ad * m->best_t < m->best_d * m->t);
    m->best_d = select(m->best_d, ad, better);
    m->best_t = select(m->best_t, m->t, better);
    m->best_id = select(m->best_id, did, better);
    const VI go = ok & !hnow;
    /* Out of the band it passed, a resumed ray is an ordinary one again: the tight test costs steps. */
    m->es = select(m->es, VF_(1.0f), go & (d >= band));
    const VF t_from = m->t;
#if RELAX
    const VF step = d * m->omega;
    m->prev_r = select(m->prev_r, ad, go);
    m->prev_step = select(m->prev_step, step, go);
    m->prev_step = select(m->prev_step, VF_(0.0f), wl); /* a world step is never undone */
    m->t = select(m->t, m->t + step, go);
#else
    m->t = select(m->t, m->t + d, go);
#endif
    m->t = select(m->t, m->t + d, wl);
    /* The secant's other end: this sample, or none after a world step (its d is a bound, not the distance). */
    m->pt = select(m->pt, select(t_from, m->t, wl), go | wl);
    m->pd = select(m->pd, d, go);
    const VI out_far = (go | wl | fail) & (m->t >= t_lim); /* an undone step's plain one too */
    /* Out of steps: the best candidate, if it is close enough to a surface. */
    const VI exhausted = m->marching & !hnow & !out_far & (m->nsteps >= max_steps);
    const VI fb = exhausted & (m->best_d < eps_fb * m->best_t);
    m->t = select(m->t, m->best_t, fb);
    const VI newhit = hnow | fb;
    m->id = select(m->id, select(m->best_id, did, hnow), newhit);
    m->hit |= newhit;
    m->marching &= !(newhit | out_far | exhausted);
    m->marching |= resume; /* from the next sample on: this one's d is not the distance at t_safe */

    VI final = newhit;
    /* Only in a step where some lane hits (once per lane): most steps of most packets skip it whole, which
     * leaves every lane as it was (each assignment below is masked by hnow). */
    if (refine > 0 && VANY(hnow)) {
        const VF tr = march_secant(m->pt, m->pd, m->t, d, refine > 1 ? MARCH_REACH : MARCH_REACH_LAST);
        if (refine > 1) {
            /* Samples count as steps, within max_steps: the last step's hit keeps the secant alone. */
            /* ... and a hit at t = 0 (the eye on or inside a surface) is exact. */
            /* ... and a face-on hit (MARCH_FACE_COS) keeps the secant's root unchecked. */
            /* Off, no lane's test is computed (the room's trace on PoCL read 1.013x with it always there). */
            VI face_on = VI_(0);
            if (MARCH_FACE_COS(refine_arg) > 0) {
                const float face_cos = (float)MARCH_FACE_COS(refine_arg) * (1.0f / 255.0f);
                face_on = (d > 0.0f) & (m->t > m->pt) & (m->pd - d >= face_cos * (m->t - m->pt));
            }
            /* A soft hit whose secant aims beyond t_lim marches on with the plain step, with no zone (as in
             * the refinement above). */
            const VI soft = hnow & !in_band;
            const VF trs = select(tr, march_secant(m->pt, m->pd, m->t, d, MARCH_REACH_SOFT), soft);
            const VI on = soft & (trs >= t_lim);
            m->hit &= !on;
            m->marching |= on;
            m->nref = select(m->nref, m->nref | MARCH_NOZONE, on);
            const VI check = hnow & !on & (m->nsteps < max_steps) & (m->t > 0.0f) & !face_on;
            m->pt = select(m->pt, m->t, check | on);
            m->pd = select(m->pd, d, check | on);
            m->nref = select(m->nref, VI_(refine - 1) | select(VI_(0), VI_(MARCH_SOFT), soft), check);
            m->refining |= check;
            final = newhit & !check & !on;
            m->t = select(select(m->t, trs, hnow), m->t + d, on);
            m->marching &= !(on & (m->t >= t_lim));
        } else {
            m->t = select(m->t, tr, hnow);
        }
    }
    return final | done_r;
}

#endif
