/* ies_bake irradiance kernels. OpenCL C 1.2, float32 only, one code path for CPUs and GPUs.
 *
 * Frames and units: positions in metres (world), normals unit (world), as (n, 4) float arrays
 * (w unused) read with scalar loads. light_from_world is passed as three 4-float rows per light. Profile grids are octahedral maps of the light-frame sphere with a
 * one-cell border (see ies.py: ProfileGrid), concatenated in one float buffer; every light carries
 * (offset, R) into it. Candela in, lux out.
 *
 * Layouts: per-(light, sample) arrays are light-major, index = light * n_samples + sample, so that
 * work-items (samples) of one light touch consecutive addresses and the host's compaction of
 * non-zero pairs yields rays grouped by light (coherent for Embree).
 *
 * Build options (-D): LOCAL_SIZE, the fixed work-group size every launch uses.
 */

/* Math helpers. Under clang-based compilers (PoCL, and the AMD / Intel / Apple stacks) the
 * __builtin_ forms lower straight to LLVM intrinsics, which PoCL's work-group vectoriser can
 * widen; the OpenCL library calls stay opaque calls at that stage and block vectorisation of the
 * whole kernel (measured 2.5x slower on PoCL). Elsewhere the standard builtins are used. */
#if defined(__clang__)
#define IB_SQRT(x) __builtin_sqrtf(x)
#define IB_FABS(x) __builtin_fabsf(x)
#define IB_FMIN(a, b) __builtin_fminf(a, b)
#define IB_FMAX(a, b) __builtin_fmaxf(a, b)
#else
#define IB_SQRT(x) sqrt(x)
#define IB_FABS(x) fabs(x)
#define IB_FMIN(a, b) fmin(a, b)
#define IB_FMAX(a, b) fmax(a, b)
#endif

/* Bilinear lookup of an octahedral profile grid for a light-frame direction (wx, wy, wz), any
 * non-zero length. No trigonometry: one L1 normalisation, a fold for the upper hemisphere, four
 * gathers. Written with scalar arithmetic and always inlined: PoCL's work-group vectoriser gives up
 * on loops that call non-inlined functions or builtins returning vectors (dot, mix, clamp on
 * float3), which made this kernel 4x slower. */
inline __attribute__((always_inline))
float grid_lookup(global const float *grid, int R, float wx, float wy, float wz)
{
    float inv_l1 = 1.0f / (IB_FABS(wx) + IB_FABS(wy) + IB_FABS(wz));
    float sx = wx * inv_l1;
    float sy = wy * inv_l1;
    float sz = wz * inv_l1;
    /* sgn(0) = +1, as in the host twin */
    float fu = sx >= 0.0f ? 1.0f - IB_FABS(sy) : IB_FABS(sy) - 1.0f;
    float fv = sy >= 0.0f ? 1.0f - IB_FABS(sx) : IB_FABS(sx) - 1.0f;
    float u = sz > 0.0f ? fu : sx;
    float v = sz > 0.0f ? fv : sy;
    float hr = 0.5f * (float)R;
    float hi = (float)R + 0.5f;
    float fx = IB_FMIN(IB_FMAX(u * hr + (hr + 0.5f), 0.5f), hi);
    float fy = IB_FMIN(IB_FMAX(v * hr + (hr + 0.5f), 0.5f), hi);
    int i0 = (int)fx;
    int j0 = (int)fy;
    i0 = i0 > R ? R : i0;
    j0 = j0 > R ? R : j0;
    float tx = fx - (float)i0;
    float ty = fy - (float)j0;
    int o = j0 * (R + 2) + i0;
    float a0 = grid[o], a1 = grid[o + 1];
    float b0 = grid[o + R + 2], b1 = grid[o + R + 3];
    float top = a0 + (a1 - a0) * tx;
    float bot = b0 + (b1 - b0) * tx;
    return top + (bot - top) * ty;
}

/* Unshadowed contribution per (light, sample), without the light's multiplier and colour:
 *     c = I_l(w) * max(0, n . d) / r^2         [lux per unit multiplier]
 * w = light_from_world * (p - x_l), the direction from the light to the sample in its frame.
 * Samples closer than 1e-6 m to a light get 0 (the point-light singularity).
 * 2-D range (sample, light): one pair per work-item and no data-dependent branch, so the
 * work-group loop over samples vectorises. */
kernel void contribution(const int n_samples, const int n_lights,
                         global const float *pos,         /* (k, 4) sample positions, metres */
                         global const float *nrm,         /* (k, 4) unit shading normals */
                         global const float *light_pos,   /* (L, 4) light positions, metres */
                         global const float *light_rot,   /* (L, 3, 4) rows of light_from_world */
                         global const int *light_grid,    /* (L, 2) (offset, R) into grids */
                         global const float *grids,
                         global float *out)               /* (L, k) light-major */
{
    /* Scalar loads only: a float4 load is an instruction the loop vectoriser cannot widen. */
    int i = get_global_id(0);
    int l = get_global_id(1);
    if (i >= n_samples)
        return;
    float dx = light_pos[4 * l] - pos[4 * i];
    float dy = light_pos[4 * l + 1] - pos[4 * i + 1];
    float dz = light_pos[4 * l + 2] - pos[4 * i + 2];
    float r2 = dx * dx + dy * dy + dz * dz;
    float inv_r = 1.0f / IB_SQRT(r2);
    float cosn = (nrm[4 * i] * dx + nrm[4 * i + 1] * dy + nrm[4 * i + 2] * dz) * inv_r;
    global const float *m = light_rot + 12 * l;
    /* light -> sample is -d; the lookup needs only its direction, so no normalisation */
    float wx = -(m[0] * dx + m[1] * dy + m[2] * dz);
    float wy = -(m[4] * dx + m[5] * dy + m[6] * dz);
    float wz = -(m[8] * dx + m[9] * dy + m[10] * dz);
    float candela = grid_lookup(grids + light_grid[2 * l], light_grid[2 * l + 1], wx, wy, wz);
    out[l * n_samples + i] = (cosn > 0.0f && r2 > 1e-12f) ? candela * cosn * inv_r * inv_r : 0.0f;
}

/* Shadow rays for the pairs that survived culling. pair[q] = light * n_samples + sample.
 * Origin: sample offset by eps along the geometric normal, on the side facing the light (Embree's
 * tnear is 0, so the ray must not start on its own surface). The ray ends eps short of the light,
 * so a light mounted flush on a surface is not shadowed by that surface.
 * Outputs are packed float triples (not float3, which is 16 bytes) for embreex's (n, 3) arrays;
 * origins are written relative to ``shift`` (the tracer's recentred frame, which keeps float32
 * precision in scenes far from the origin) so the tracer needs no per-ray conversion. */
kernel void shadow_rays(const int n_pairs, const int n_samples, const float eps,
                        const float4 shift,             /* subtracted from origins (tracer's frame) */
                        global const int *pair,
                        global const float *pos,        /* (k, 4) */
                        global const float *geo,        /* (k, 4) unit geometric normals */
                        global const float *light_pos,  /* (L, 4) */
                        global float *org,              /* (n, 3) */
                        global float *dir,              /* (n, 3) */
                        global float *tfar)             /* (n) */
{
    int q = get_global_id(0);
    if (q >= n_pairs)
        return;
    int code = pair[q];
    /* code / n_samples without an integer division, which CPUs cannot vectorise: a float
     * estimate, then one correction step each way (the estimate is off by at most one). */
    int l = (int)((float)code * (1.0f / (float)n_samples));
    int s = code - l * n_samples;
    l = s < 0 ? l - 1 : (s >= n_samples ? l + 1 : l);
    s = code - l * n_samples;
    float px = pos[4 * s], py = pos[4 * s + 1], pz = pos[4 * s + 2];
    float gx = geo[4 * s], gy = geo[4 * s + 1], gz = geo[4 * s + 2];
    float xx = light_pos[4 * l], xy = light_pos[4 * l + 1], xz = light_pos[4 * l + 2];
    float side = (gx * (xx - px) + gy * (xy - py) + gz * (xz - pz)) >= 0.0f ? eps : -eps;
    float ox = px + side * gx, oy = py + side * gy, oz = pz + side * gz;
    float dx = xx - ox, dy = xy - oy, dz = xz - oz;
    float len = IB_SQRT(dx * dx + dy * dy + dz * dz);
    float inv = 1.0f / len;
    org[3 * q] = ox - shift.x;
    org[3 * q + 1] = oy - shift.y;
    org[3 * q + 2] = oz - shift.z;
    dir[3 * q] = dx * inv;
    dir[3 * q + 1] = dy * inv;
    dir[3 * q + 2] = dz * inv;
    tfar[q] = IB_FMAX(len - eps, 0.0f);
}

/* Per-texel irradiance: mean over the texel's valid samples of sum_l contrib * (multiplier * colour).
 * Samples are sorted by texel; texel t owns samples [start[t], start[t+1]). Occluded pairs were
 * zeroed by the host. out[t] = (R, G, B) lux and the number of valid samples. */
kernel void accumulate(const int n_texels, const int n_samples, const int n_lights,
                       global const int *start,         /* (t + 1) */
                       global const uchar *valid,       /* (k) */
                       global const float *contrib,     /* (L, k) */
                       global const float *light_rgb,   /* (L, 4) multiplier * colour */
                       global float *out)               /* (t, 4) */
{
    int t = get_global_id(0);
    if (t >= n_texels)
        return;
    int s0 = start[t];
    int s1 = start[t + 1];
    float r = 0.0f, g = 0.0f, b = 0.0f, count = 0.0f;
    for (int s = s0; s < s1; ++s) {
        if (!valid[s])
            continue;
        count += 1.0f;
        for (int l = 0; l < n_lights; ++l) {
            float c = contrib[l * n_samples + s];
            r += c * light_rgb[4 * l];
            g += c * light_rgb[4 * l + 1];
            b += c * light_rgb[4 * l + 2];
        }
    }
    float inv = count > 0.0f ? 1.0f / count : 0.0f;
    out[4 * t] = r * inv;
    out[4 * t + 1] = g * inv;
    out[4 * t + 2] = b * inv;
    out[4 * t + 3] = count;
}
