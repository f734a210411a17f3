/* primary.h: the primary ray of a packet's pixels, one formula for every kernel that retraces or reads the
 * G-buffer along it (trace.cl, naive.cl, trace_box.cl, thickness.cl, low_sample.h), so their rays agree bit
 * for bit with the ones that made the depth they read.
 *
 * lx, ly: each lane's pixel; right, up, fwd: the camera's basis scaled to the image (hostsched/camera.py);
 * jit: the sub-pixel jitter (TAA). Returns the unit direction through the pixel's centre plus the jitter.
 *
 * Needs: platform.h (VF, VI, V3).
 */
#ifndef CLSDF_PRIMARY_H
#define CLSDF_PRIMARY_H

inline V3 primary_dir(VI lx, VI ly, int width, int height, float4 right, float4 up, float4 fwd, float4 jit) {
    const VF sx = (VI_TO_VF(lx) + 0.5f + jit.x) * (2.0f / (float)width) - 1.0f;
    const VF sy = 1.0f - (VI_TO_VF(ly) + 0.5f + jit.y) * (2.0f / (float)height);
    return v3_norm(v3(fwd.x + sx * right.x + sy * up.x, fwd.y + sx * right.y + sy * up.y,
                      fwd.z + sx * right.z + sy * up.z));
}

#endif
