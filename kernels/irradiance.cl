/* ies_bake irradiance kernels. OpenCL C 1.2, float32 only, one code path for CPUs and GPUs.
 *
 * Frames and units: positions in metres (world), normals unit (world). light_from_world is passed
 * as three float4 rows per light. Profile grids are octahedral maps of the light-frame sphere with a
 * one-cell border (see ies.py: ProfileGrid), concatenated in one float buffer; every light carries
 * (offset, R) into it. Candela in, lux out.
 *
 * Layouts: per-(light, sample) arrays are light-major, index = light * n_samples + sample, so that
 * work-items (samples) of one light touch consecutive addresses and the host's compaction of
 * non-zero pairs yields rays grouped by light (coherent for Embree).
 *
 * Build options (-D): LOCAL_SIZE, the fixed work-group size every launch uses.
 */

/* Bilinear lookup of an octahedral profile grid for a unit light-frame direction w.
 * No trigonometry: one L1 normalisation, a fold for the upper hemisphere, four gathers. */
inline float grid_lookup(global const float *grid, int R, float3 w)
{
    float inv_l1 = 1.0f / (fabs(w.x) + fabs(w.y) + fabs(w.z));
    float sx = w.x * inv_l1;
    float sy = w.y * inv_l1;
    float sz = w.z * inv_l1;
    /* copysign gives sgn(0) = +1 for +0.0; the host twin uses the same rule */
    float fu = (1.0f - fabs(sy)) * (sx >= 0.0f ? 1.0f : -1.0f);
    float fv = (1.0f - fabs(sx)) * (sy >= 0.0f ? 1.0f : -1.0f);
    float u = sz > 0.0f ? fu : sx;
    float v = sz > 0.0f ? fv : sy;
    float fr = (float)R;
    float fx = clamp((u + 1.0f) * 0.5f * fr + 0.5f, 0.5f, fr + 0.5f);
    float fy = clamp((v + 1.0f) * 0.5f * fr + 0.5f, 0.5f, fr + 0.5f);
    int i0 = min((int)fx, R);
    int j0 = min((int)fy, R);
    float tx = fx - (float)i0;
    float ty = fy - (float)j0;
    int W = R + 2;
    global const float *row0 = grid + j0 * W + i0;
    global const float *row1 = row0 + W;
    float a = mix(row0[0], row0[1], tx);
    float b = mix(row1[0], row1[1], tx);
    return mix(a, b, ty);
}

/* Unshadowed contribution per (light, sample), without the light's multiplier and colour:
 *     c = I_l(w) * max(0, n . d) / r^2         [lux per unit multiplier]
 * w = light_from_world * (p - x_l) / r, the direction from the light to the sample in its frame.
 * Samples closer than 1e-6 m to a light get 0 (the point-light singularity). */
kernel void contribution(const int n_samples, const int n_lights,
                         global const float4 *pos,        /* (k) sample positions, metres */
                         global const float4 *nrm,        /* (k) unit shading normals */
                         global const float4 *light_pos,  /* (L) light positions, metres */
                         global const float4 *light_rot,  /* (3L) rows of light_from_world */
                         global const int2 *light_grid,   /* (L) (offset, R) into grids */
                         global const float *grids,
                         global float *out)               /* (L, k) light-major */
{
    int i = get_global_id(0);
    if (i >= n_samples)
        return;
    float3 p = pos[i].xyz;
    float3 n = nrm[i].xyz;
    for (int l = 0; l < n_lights; ++l) {
        float3 d = light_pos[l].xyz - p;
        float r2 = dot(d, d);
        float inv_r = rsqrt(r2);
        float cosn = dot(n, d) * inv_r;
        float value = 0.0f;
        if (cosn > 0.0f && r2 > 1e-12f) {
            float3 w = -d * inv_r;
            float3 wl = (float3)(dot(light_rot[3 * l].xyz, w),
                                 dot(light_rot[3 * l + 1].xyz, w),
                                 dot(light_rot[3 * l + 2].xyz, w));
            int2 g = light_grid[l];
            value = grid_lookup(grids + g.x, g.y, wl) * cosn / r2;
        }
        out[l * n_samples + i] = value;
    }
}

/* Shadow rays for the pairs that survived culling. pair[q] = light * n_samples + sample.
 * Origin: sample offset by eps along the geometric normal, on the side facing the light (Embree's
 * tnear is 0, so the ray must not start on its own surface). The ray ends eps short of the light,
 * so a light mounted flush on a surface is not shadowed by that surface.
 * Outputs are packed float triples (not float3, which is 16 bytes) for embreex's (n, 3) arrays. */
kernel void shadow_rays(const int n_pairs, const int n_samples, const float eps,
                        global const int *pair,
                        global const float4 *pos,
                        global const float4 *geo,       /* (k) unit geometric normals */
                        global const float4 *light_pos,
                        global float *org,              /* (n, 3) */
                        global float *dir,              /* (n, 3) */
                        global float *tfar)             /* (n) */
{
    int q = get_global_id(0);
    if (q >= n_pairs)
        return;
    int code = pair[q];
    int l = code / n_samples;
    int s = code - l * n_samples;
    float3 p = pos[s].xyz;
    float3 ng = geo[s].xyz;
    float3 x = light_pos[l].xyz;
    float side = dot(ng, x - p) >= 0.0f ? eps : -eps;
    float3 o = p + side * ng;
    float3 d = x - o;
    float len = length(d);
    float3 u = d / len;
    vstore3(o, q, org);
    vstore3(u, q, dir);
    tfar[q] = fmax(len - eps, 0.0f);
}

/* Per-texel irradiance: mean over the texel's valid samples of sum_l contrib * (multiplier * colour).
 * Samples are sorted by texel; texel t owns samples [start[t], start[t+1]). Occluded pairs were
 * zeroed by the host. Result is RGB lux in .xyz and the number of valid samples in .w. */
kernel void accumulate(const int n_texels, const int n_samples, const int n_lights,
                       global const int *start,         /* (t + 1) */
                       global const uchar *valid,       /* (k) */
                       global const float *contrib,     /* (L, k) */
                       global const float4 *light_rgb,  /* (L) multiplier * colour */
                       global float4 *out)              /* (t) */
{
    int t = get_global_id(0);
    if (t >= n_texels)
        return;
    int s0 = start[t];
    int s1 = start[t + 1];
    float3 sum = (float3)(0.0f);
    float count = 0.0f;
    for (int s = s0; s < s1; ++s) {
        if (!valid[s])
            continue;
        count += 1.0f;
        for (int l = 0; l < n_lights; ++l)
            sum += contrib[l * n_samples + s] * light_rgb[l].xyz;
    }
    float inv = count > 0.0f ? 1.0f / count : 0.0f;
    out[t] = (float4)(sum * inv, count);
}
