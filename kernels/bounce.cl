/* Bounced light: the gather of one bounce (see ies_bake/indirect/gather.py for the physics).
 *
 *     gather_rays        K quasi-Monte Carlo cosine-weighted rays per gather point
 *     gather_hits        Embree's closest-hit primitive -> barycentrics -> lightmap UV -> bilinear
 *                        fetch of the radiosity atlases B (lm/m^2: the total and every light
 *                        group's, stacked, found once a hit); back faces and misses give 0
 *     gather_accumulate  per gather point: mean over its K rays (the next bounce's irradiance,
 *                        lux), the half-difference of its two independent halves, back-face share
 *
 * Twins: ies_bake/device/bounce_twin.py (tests/test_bounce_kernels.py holds them together).
 * Layouts: gather points are (3, n) structure-of-arrays floats; rays are point-major,
 * q = i * K + j, stored (3, n * K) like the shadow rays (embreex reads transposed views). K is a
 * power of two (lk = log2 K), so the ray -> point split is a shift. Origins and triangle corners
 * are relative to ``shift`` (the tracer's recentred frame). Float32 throughout, one code path.
 */

/* lowbias32 (C. Wellons): a 32-bit integer hash with good avalanche; keys the scrambles. */
inline uint ib_mix32(uint x)
{
    x ^= x >> 16;
    x *= 0x7feb352dU;
    x ^= x >> 15;
    x *= 0x846ca68bU;
    x ^= x >> 16;
    return x;
}

/* The ray origin of a gather: the point off its surface by its own floating-point error bound,
 * irradiance.cl's offset_ray_origin with position_error (the shadow rays' rule), on the side of
 * its unit geometric normal (every gather ray leaves towards it), or ``bias`` metres when
 * bias > 0 (the user's --shadow-bias). The point's triangle is not known here, so the magnitude
 * of its corners is bounded by the point's own plus the scene's longest edge ``extent``, and by
 * the scene's largest coordinate magnitude ``mag_max``. The ONE place this offset is made on the
 * device; bounce_twin.gather_origin is its twin. */
inline float3 ib_gather_origin(float3 p, float3 n, float bias, float extent, float mag_max)
{
    float m = fmin(fmax(fabs(p.x), fmax(fabs(p.y), fabs(p.z))) + extent, mag_max);
    float ex, ey, ez, ox, oy, oz;
    position_error(p.x, p.y, p.z, m, &ex, &ey, &ez);
    offset_ray_origin(p.x, p.y, p.z, ex, ey, ez, n.x, n.y, n.z, 1.0f, bias, &ox, &oy, &oz);
    return (float3)(ox, oy, oz);
}

/* Rays of gather points: ray j of point i takes point (j mod K/2) of the 2-D Sobol' net ``sobol``
 * (K/2 pairs of uint32), digitally shifted (XOR) by a hash of (key[i], bounce, half) with
 * half = j / (K/2): the two halves are independently scrambled (0, m, 2)-nets, so their means are
 * two independent estimates (the error estimate) and each keeps the net's stratification. The
 * point (u1, u2) maps to the cosine-weighted hemisphere (Malley: r = sqrt(u1), phi = 2 pi u2) in
 * the tangent frame of Duff et al. 2017 around the geometric normal (irradiance.cl's
 * frame_to_world, written out here for eight directions at once).
 *
 * One work-item builds 8 consecutive rays q = 8 t .. 8 t + 7 (global size n_rays / 8; K >= 16 is
 * a multiple of 8, so the 8 rays share their point and half) in float8: PoCL runs the explicit
 * vector builtins (sqrt, sincos) on SIMD lanes but calls the scalar ones once per work-item, which
 * made cos and sin ~80 % of this kernel. Same operations, same rounding as one ray per work-item:
 * PoCL's sincos on float8 returns the bits of its scalar sin and cos for every one of the 2^24
 * values phi takes. */
kernel void gather_rays(const int n_rays, const int lk, const uint bounce, const float eps,
                        const float extent, const float mag_max, const float4 shift,
                        global const float *pos,        /* (3, n) points, metres */
                        global const float *geo,        /* (3, n) unit geometric normals */
                        global const uint *key,         /* (n) per-point keys (instance, texel) */
                        global const uint *sobol,       /* (K/2, 2) */
                        global float *org,              /* (3, n * K) */
                        global float *dir)              /* (3, n * K) */
{
    int t = get_global_id(0);
    int q0 = 8 * t;
    if (q0 >= n_rays)
        return;
    int n = n_rays >> lk;
    int i = q0 >> lk;
    int j0 = q0 & ((1 << lk) - 1);
    int half_k = 1 << (lk - 1);
    uint h = (uint)(j0 >> (lk - 1));
    int s0 = j0 & (half_k - 1);
    uint seed = ib_mix32(key[i] ^ ib_mix32(2u * bounce + h + 0x9e3779b9U));
    uint sx = seed;
    uint sy = ib_mix32(seed ^ 0x68e31da4U);
    uint16 sob = vload16(s0 >> 3, sobol);              /* pairs s0 .. s0 + 7, x and y interleaved */
    float8 u1 = convert_float8((sob.even ^ sx) >> 8) * 5.9604644775390625e-8f + 2.98023223876953125e-8f;
    float8 u2 = convert_float8((sob.odd ^ sy) >> 8) * 5.9604644775390625e-8f + 2.98023223876953125e-8f;
    float8 r = sqrt(u1);
    float8 phi = 6.283185307179586f * u2;
    float8 cphi;
    float8 sphi = sincos(phi, &cphi);
    float8 lx = r * cphi;
    float8 ly = r * sphi;
    float8 lz = sqrt(fmax(1.0f - u1, 0.0f));
    float nx = geo[i], ny = geo[n + i], nz = geo[2 * n + i];
    float3 o = ib_gather_origin((float3)(pos[i], pos[n + i], pos[2 * n + i]), (float3)(nx, ny, nz), eps,
                                extent, mag_max);
    vstore8((float8)(o.x - shift.x), t, org);
    vstore8((float8)(o.y - shift.y), t, org + n_rays);
    vstore8((float8)(o.z - shift.z), t, org + 2 * n_rays);
    /* frame_to_world (irradiance.cl), the same expressions on eight directions */
    float sg = nz >= 0.0f ? 1.0f : -1.0f;
    float a = -1.0f / (sg + nz);
    float b = nx * ny * a;
    float tx = 1.0f + sg * nx * nx * a, ty = sg * b, tz = -sg * nx;
    float bx = b, by = sg + ny * ny * a, bz = -ny;
    vstore8(tx * lx + bx * ly + nx * lz, t, dir);
    vstore8(ty * lx + by * ly + ny * lz, t, dir + n_rays);
    vstore8(tz * lx + bz * ly + nz * lz, t, dir + 2 * n_rays);
}

/* gather_hits' bilinear fetch of atlas g of the n_atlas stacked in ``atlas`` at taps t.. with
 * weights w.. (0 unless ``front``), written with the back-face flag to out[g] ((4, m), ray k). */
inline void ib_fetch(global const float *atlas, int n_atlas, int g, int front, int t00, int t01, int t10,
                     int t11, float w00, float w01, float w10, float w11, float back, global float *out,
                     int m, int k)
{
    float cr = 0.0f, cg = 0.0f, cb = 0.0f;
    if (front) {
        global const float *a00 = atlas + 4 * (t00 * n_atlas + g);
        global const float *a01 = atlas + 4 * (t01 * n_atlas + g);
        global const float *a10 = atlas + 4 * (t10 * n_atlas + g);
        global const float *a11 = atlas + 4 * (t11 * n_atlas + g);
        cr = w00 * a00[0] + w01 * a01[0] + w10 * a10[0] + w11 * a11[0];
        cg = w00 * a00[1] + w01 * a01[1] + w10 * a10[1] + w11 * a11[1];
        cb = w00 * a00[2] + w01 * a01[2] + w10 * a10[2] + w11 * a11[2];
    }
    global float *o = out + 4 * (size_t)m * g;
    o[k] = cr;
    o[m + k] = cg;
    o[2 * m + k] = cb;
    o[3 * m + k] = back;
}

/* Radiosity seen by each ray, in every atlas at once. tri (F, 16) per triangle of the concatenated
 * scene mesh:
 *   [v0.xyz, uv0.u, e1.xyz, uv0.v, e2.xyz, uv1.u, uv1.v, uv2.u, uv2.v, map]
 * (v0 relative to shift, e1 = v1 - v0, e2 = v2 - v0, metres; UVs of the lightmap set; map the
 * index of the triangle's map, as int bits: one 64-byte line a hit, no second random read).
 * Barycentrics come from Moller-Trumbore on the hit triangle alone; det = e1 . (d x e2) =
 * -d . (e1 x e2) > 0 exactly when the ray meets the counter-clockwise front face, so det <= 0
 * (back face, or edge-on) brings nothing. The hit's UV is looked up bilinearly (texel centres at
 * ((c + 1/2) / W, (r + 1/2) / H), clamped at the map's edges) in the map of the triangle's
 * instance inside each of the first ``na`` of the ``n_atlas`` atlases stacked in ``atlas``
 * ((texels, 4 n_atlas) float32: texel t of atlas a at 4 (t n_atlas + a), R, G, B radiosity,
 * unused; the total, then the light groups'): the record, barycentrics and taps are found once
 * for all of them, and each atlas's fetch is the same expression as with one atlas, so the same
 * bits. Rays q0 .. q0 + m - 1 of the n_rays (m = the global size), out (na, 4, m): R, G, B and 1
 * for a back-face hit (else 0). */
kernel void gather_hits(const int n_rays, const int q0, const int m, const int n_atlas, const int na,
                        global const int *prim,         /* (n) closest hit, -1 = miss */
                        global const float *org,        /* (3, n) */
                        global const float *dir,        /* (3, n) */
                        global const float *tri,        /* (F, 16) */
                        global const int *maps,         /* (M, 4) offset (texels), W, H, 0 */
                        global const float *atlas,      /* (texels, 4 n_atlas) */
                        global float *out)              /* (na, 4, m) */
{
    int k = get_global_id(0);
    if (k >= m)
        return;
    int q = q0 + k;
    int f = prim[q];
    float back = 0.0f;
    int front = 0;
    int t00 = 0, t01 = 0, t10 = 0, t11 = 0;
    float w00 = 0.0f, w01 = 0.0f, w10 = 0.0f, w11 = 0.0f;
    if (f >= 0) {
        global const float *t = tri + 16 * f;
        float dx = dir[q], dy = dir[n_rays + q], dz = dir[2 * n_rays + q];
        float e1x = t[4], e1y = t[5], e1z = t[6];
        float e2x = t[8], e2y = t[9], e2z = t[10];
        float px = dy * e2z - dz * e2y, py = dz * e2x - dx * e2z, pz = dx * e2y - dy * e2x;
        float det = e1x * px + e1y * py + e1z * pz;
        if (det > 0.0f) {
            float inv = 1.0f / det;
            float sx = org[q] - t[0], sy = org[n_rays + q] - t[1], sz = org[2 * n_rays + q] - t[2];
            float b1 = (sx * px + sy * py + sz * pz) * inv;
            float qx = sy * e1z - sz * e1y, qy = sz * e1x - sx * e1z, qz = sx * e1y - sy * e1x;
            float b2 = (dx * qx + dy * qy + dz * qz) * inv;
            b1 = clamp(b1, 0.0f, 1.0f);
            b2 = clamp(b2, 0.0f, 1.0f);
            float sum = b1 + b2;
            if (sum > 1.0f) {
                b1 = b1 / sum;
                b2 = b2 / sum;
            }
            float u = t[3] + b1 * (t[11] - t[3]) + b2 * (t[13] - t[3]);
            float v = t[7] + b1 * (t[12] - t[7]) + b2 * (t[14] - t[7]);
            int mi = as_int(t[15]);
            int off = maps[4 * mi], W = maps[4 * mi + 1], H = maps[4 * mi + 2];
            float x = clamp(u * (float)W - 0.5f, 0.0f, (float)(W - 1));
            float y = clamp(v * (float)H - 0.5f, 0.0f, (float)(H - 1));
            int x0 = (int)x, y0 = (int)y;
            int x1 = min(x0 + 1, W - 1), y1 = min(y0 + 1, H - 1);
            float fx = x - (float)x0, fy = y - (float)y0;
            t00 = off + y0 * W + x0;
            t01 = off + y0 * W + x1;
            t10 = off + y1 * W + x0;
            t11 = off + y1 * W + x1;
            w00 = (1.0f - fx) * (1.0f - fy);
            w01 = fx * (1.0f - fy);
            w10 = (1.0f - fx) * fy;
            w11 = fx * fy;
            front = 1;
        } else {
            back = det < 0.0f ? 1.0f : 0.0f;
        }
    }
    /* atlas 0 (the total) outside the loop: with every atlas in the loop the kernel ran ~10 %
     * slower on the plain bake's single atlas (PoCL, event times, interleaved medians) */
    ib_fetch(atlas, n_atlas, 0, front, t00, t01, t10, t11, w00, w01, w10, w11, back, out, m, k);
    for (int g = 1; g < na; ++g)
        ib_fetch(atlas, n_atlas, g, front, t00, t01, t10, t11, w00, w01, w10, w11, back, out, m, k);
}

/* Per gather point i: its K rays q = i * K + j, summed in order j = 0 .. K - 1 (one fixed order,
 * so results never depend on the batching), each half on its own. For a cosine-weighted ray set
 * the irradiance is E = (pi / K) sum L = (1 / K) sum B (L = B / pi).
 * out (n, 8): mean R, G, B (lux), back-face share, (E_a - E_b) / 2 R, G, B, 0. Row g of a
 * 2-D launch (one row per atlas) reads hits[g] and writes out[g]. */
kernel void gather_accumulate(const int n_pts, const int lk,
                              global const float *hits,   /* (rows, 4, n * K) from gather_hits */
                              global float *out)          /* (rows, n, 8) */
{
    int i = get_global_id(0);
    if (i >= n_pts)
        return;
    int K = 1 << lk;
    int half_k = K >> 1;
    int n = n_pts * K;
    hits += 4 * (size_t)n * get_global_id(1);
    out += 8 * (size_t)n_pts * get_global_id(1);
    float ar = 0.0f, ag = 0.0f, ab = 0.0f, br = 0.0f, bg = 0.0f, bb = 0.0f, back = 0.0f;
    for (int j = 0; j < half_k; ++j) {
        int q = i * K + j;
        ar += hits[q];
        ag += hits[n + q];
        ab += hits[2 * n + q];
        back += hits[3 * n + q];
    }
    for (int j = half_k; j < K; ++j) {
        int q = i * K + j;
        br += hits[q];
        bg += hits[n + q];
        bb += hits[2 * n + q];
        back += hits[3 * n + q];
    }
    float inv_h = 1.0f / (float)half_k;
    float inv_k = 1.0f / (float)K;
    out[8 * i] = (ar + br) * inv_k;
    out[8 * i + 1] = (ag + bg) * inv_k;
    out[8 * i + 2] = (ab + bb) * inv_k;
    out[8 * i + 3] = back * inv_k;
    out[8 * i + 4] = 0.5f * (ar * inv_h - br * inv_h);
    out[8 * i + 5] = 0.5f * (ag * inv_h - bg * inv_h);
    out[8 * i + 6] = 0.5f * (ab * inv_h - bb * inv_h);
    out[8 * i + 7] = 0.0f;
}
