/* features.h: every build key must be given by the host (hostsched/features.py), 0 when off.
 * A kernel tests keys with #if; a key the host forgot is a build error here, never a silent 0. */
#ifndef CLSDF_FEATURES_H
#define CLSDF_FEATURES_H
#ifndef PW
#error "build key PW missing"
#endif
#ifndef CLSDF_BUILTINS
#error "build key CLSDF_BUILTINS missing"
#endif
#ifndef HAS_ANALYTIC
#error "build key HAS_ANALYTIC missing"
#endif
#ifndef HAS_MESH
#error "build key HAS_MESH missing"
#endif
#ifndef FIELD_HALF
#error "build key FIELD_HALF missing"
#endif
#ifndef ID_BITS
#error "build key ID_BITS missing"
#endif
#ifndef NORMAL_TETRA
#error "build key NORMAL_TETRA missing"
#endif
#ifndef NORMAL_FORWARD
#error "build key NORMAL_FORWARD missing"
#endif
#ifndef RELAX
#error "build key RELAX missing"
#endif
#ifndef HAS_SSS
#error "build key HAS_SSS missing"
#endif
#ifndef HAS_SHADOW
#error "build key HAS_SHADOW missing"
#endif
#ifndef HAS_AO
#error "build key HAS_AO missing"
#endif
#ifndef TILE_CULL
#error "build key TILE_CULL missing"
#endif
#ifndef TAA
#error "build key TAA missing"
#endif
#ifndef MOTION_BLUR
#error "build key MOTION_BLUR missing"
#endif
#ifndef WORLD_FIELD
#error "build key WORLD_FIELD missing"
#endif
#ifndef BOX_KEY64
#error "build key BOX_KEY64 missing"
#endif
#ifndef N_OBJECTS
#error "build key N_OBJECTS missing"
#endif
#ifndef PACKET_LIST
#error "build key PACKET_LIST missing"
#endif
#ifndef BOUND_SKIP
#error "build key BOUND_SKIP missing"
#endif

/* Scenes without mesh fields march on distances alone and take each hit's object ID once, at its final point
 * (trace.cl, naive.cl). Their march reads nothing else of the nearest object (an is every lane, wh and lb
 * none), and an ID kept at every step costs a compare and a second select per object: scene A's trace took
 * 0.82x on Intel and 0.88x on PoCL without it (perf/README.md, "Session 19"). Scenes with mesh fields need
 * the nearest object's kind at every sample (march.h: the mesh band, pass-by) and keep the ID with it. */
#define ID_AFTER (!HAS_MESH)

#if ID_BITS == 8
typedef uchar obj_id_t;
#define ID_NONE 255
#else
typedef ushort obj_id_t;
#define ID_NONE 65535
#endif
#endif
