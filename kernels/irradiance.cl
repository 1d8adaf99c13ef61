/* ies_bake irradiance kernels. OpenCL C 1.2, float32 only, one code path for CPUs and GPUs.
 *
 * Frames and units: positions in metres in the scene frame (world minus the scene's float64
 * origin, see scene/model.py), normals unit. Per-sample vectors are
 * structure-of-arrays, (3, k) floats (all x, then all y, then all z), so that consecutive
 * work-items load consecutive floats: interleaved (k, 4) rows made the vectorised loop gather,
 * which cost a third of the contribution kernel's time. Per-light records are (L, 4) rows
 * (w unused); light_from_world is three 4-float rows per light. Profile grids are octahedral maps
 * of the light-frame sphere sampled at (R+1)^2 nodes (see photometry/grid.py: ProfileGrid), concatenated in one
 * float buffer; every light carries (offset, R) into it. Candela in, lux out.
 *
 * Layouts: per-(light, sample) arrays are light-major, index = light * n_samples + sample, so that
 * work-items (samples) of one light touch consecutive addresses and the compaction of non-zero
 * pairs (pair_flags, count_flags, compact_flags) yields rays grouped by light (coherent for Embree).
 *
 * Build options (-D): LOCAL_SIZE, the fixed work-group size every launch uses; POSITION_ERROR and
 * TRACER_ERROR, the relative error bounds of visibility.py (their reasons are given there).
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

/* ---- Ray origins off their own surface: pbrt-v4's OffsetRayOrigin (src/pbrt/interaction.h).
 * The one rule every ray-spawning kernel uses (shadow_rays, inside_rays, and gathers of bounced
 * light); numpy twins: visibility.position_error, offset_ray_origin, end_offset. Scalar arguments
 * and private out-pointers rather than float3, which keeps PoCL's vectoriser working. */

/* Per-coordinate error bound (metres) of a float32 point p on a triangle whose corners' largest
 * coordinate magnitude is mag (scene frame): the point's own rounding, POSITION_ERROR * |p_c|, plus
 * the tracer's hit-test error near it, TRACER_ERROR * max(mag, max_c |p_c|). */
inline __attribute__((always_inline))
void position_error(float px, float py, float pz, float mag, float *ex, float *ey, float *ez)
{
    float ax = IB_FABS(px), ay = IB_FABS(py), az = IB_FABS(pz);
    float t = (float)TRACER_ERROR * IB_FMAX(mag, IB_FMAX(ax, IB_FMAX(ay, az)));
    *ex = (float)POSITION_ERROR * ax + t;
    *ey = (float)POSITION_ERROR * ay + t;
    *ez = (float)POSITION_ERROR * az + t;
}

/* x moved one ulp further in the direction of dir's sign (pbrt's NextFloatUp / NextFloatDown on
 * the bits, -0 treated as +0); x itself where dir is 0. */
inline __attribute__((always_inline))
float next_away(float x, float dir)
{
    int b = as_int(x);
    int away = (b < 0) == (dir < 0.0f) ? b + 1 : b - 1;      /* same sign: the magnitude grows */
    int zero = dir > 0.0f ? 1 : (int)0x80000001;              /* +-the smallest subnormal */
    int r = (b & 0x7fffffff) == 0 ? zero : away;
    return dir != 0.0f ? as_float(r) : x;
}

/* Origin o = p + d n for a ray leaving the surface on the side ``side`` (>= 0: the side n_g
 * points to, < 0: the back), with d = dot(|n_g|, err), or ``bias`` metres when bias > 0 (the
 * user's fixed --shadow-bias); each coordinate is then rounded one ulp further along the offset,
 * so the rounding of p + d n cannot bring it back inside the error bound. */
inline __attribute__((always_inline))
void offset_ray_origin(float px, float py, float pz, float ex, float ey, float ez,
                       float nx, float ny, float nz, float side, float bias,
                       float *ox, float *oy, float *oz)
{
    float d = IB_FABS(nx) * ex + IB_FABS(ny) * ey + IB_FABS(nz) * ez;
    d = bias > 0.0f ? bias : d;
    d = side < 0.0f ? -d : d;
    float vx = d * nx, vy = d * ny, vz = d * nz;
    *ox = next_away(px + vx, vx);
    *oy = next_away(py + vy, vy);
    *oz = next_away(pz + vz, vz);
}

/* How much a ray ending at x (a light) is shortened: ``bias`` when > 0, else the sum of x's own
 * position_error (the surface it may sit on is unknown: the worst normal's dot(|n|, err)). */
inline __attribute__((always_inline))
float end_offset(float xx, float xy, float xz, float bias)
{
    float ex, ey, ez;
    position_error(xx, xy, xz, 0.0f, &ex, &ey, &ez);
    return bias > 0.0f ? bias : ex + ey + ez;
}

/* Bilinear lookup of an octahedral profile grid for a light-frame direction (wx, wy, wz), any
 * non-zero length. No trigonometry: one L1 normalisation, a fold for the upper hemisphere, four
 * gathers of the (R+1)^2 node values (nodes on u = 0 and v = 0: see ProfileGrid for why). Written with scalar arithmetic and always inlined: PoCL's work-group vectoriser gives up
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
    float fx = IB_FMIN(IB_FMAX((u + 1.0f) * hr, 0.0f), (float)R);
    float fy = IB_FMIN(IB_FMAX((v + 1.0f) * hr, 0.0f), (float)R);
    /* the cell's corner, at most R - 1: clamped as a float before the conversion, which is the
     * same index as clamping the int after it, but an int select here kept PoCL's vectoriser
     * off the whole contribution kernel ("instruction return type cannot be vectorized";
     * 3.7x the CPU time) */
    int i0 = (int)IB_FMIN(fx, (float)(R - 1));
    int j0 = (int)IB_FMIN(fy, (float)(R - 1));
    float tx = fx - (float)i0;
    float ty = fy - (float)j0;
    int o = j0 * (R + 1) + i0;
    float a0 = grid[o], a1 = grid[o + 1];
    float b0 = grid[o + R + 1], b1 = grid[o + R + 2];
    float top = a0 + (a1 - a0) * tx;
    float bot = b0 + (b1 - b0) * tx;
    return top + (bot - top) * ty;
}

/* The world direction (wx, wy, wz) of the local direction (lx, ly, lz) in the tangent frame
 * around the unit normal (nx, ny, nz) of Duff et al. 2017 (local +Z = the normal; the numpy twins
 * use the same frame, visibility._frames). Shared by the inside-test and gather rays. */
inline __attribute__((always_inline))
void frame_to_world(float nx, float ny, float nz, float lx, float ly, float lz,
                    float *wx, float *wy, float *wz)
{
    float sg = nz >= 0.0f ? 1.0f : -1.0f;
    float a = -1.0f / (sg + nz);
    float b = nx * ny * a;
    float tx = 1.0f + sg * nx * nx * a, ty = sg * b, tz = -sg * nx;
    float bx = b, by = sg + ny * ny * a, bz = -ny;
    *wx = tx * lx + bx * ly + nx * lz;
    *wy = ty * lx + by * ly + ny * lz;
    *wz = tz * lx + bz * ly + nz * lz;
}

/* Unshadowed contribution per (light, sample), without the light's multiplier and colour:
 *     c = I_l(w) * max(0, n . d) / r^2         [lux per unit multiplier]
 * w = light_from_world * (p - x_l), the direction from the light to the sample in its frame.
 * Samples closer than 1e-6 m to a light get 0 (the point-light singularity), and so do samples
 * marked invalid (buried in geometry), so that culling drops their pairs.
 * 2-D range (sample, light): one pair per work-item and no data-dependent branch, so the
 * work-group loop over samples vectorises. */
kernel void contribution(const int n_samples, const int n_lights,
                         global const float *pos,         /* (3, k) sample positions, metres */
                         global const float *nrm,         /* (3, k) unit shading normals */
                         global const float *light_pos,   /* (L, 4) light positions, metres */
                         global const float *light_rot,   /* (L, 3, 4) rows of light_from_world */
                         global const int *light_grid,    /* (L, 2) (offset, R) into grids */
                         global const float *grids,
                         global const uchar *valid,       /* (k) 0 for samples the inside test dropped */
                         global float *out)               /* (L, k) light-major */
{
    /* Scalar loads only: a float4 load is an instruction the loop vectoriser cannot widen. */
    int i = get_global_id(0);
    int l = get_global_id(1);
    if (i >= n_samples)
        return;
    float dx = light_pos[4 * l] - pos[i];
    float dy = light_pos[4 * l + 1] - pos[n_samples + i];
    float dz = light_pos[4 * l + 2] - pos[2 * n_samples + i];
    float r2 = dx * dx + dy * dy + dz * dz;
    float inv_r = 1.0f / IB_SQRT(r2);
    float cosn = (nrm[i] * dx + nrm[n_samples + i] * dy + nrm[2 * n_samples + i] * dz) * inv_r;
    global const float *m = light_rot + 12 * l;
    /* light -> sample is -d; the lookup needs only its direction, so no normalisation */
    float wx = -(m[0] * dx + m[1] * dy + m[2] * dz);
    float wy = -(m[4] * dx + m[5] * dy + m[6] * dz);
    float wz = -(m[8] * dx + m[9] * dy + m[10] * dz);
    float candela = grid_lookup(grids + light_grid[2 * l], light_grid[2 * l + 1], wx, wy, wz);
    out[l * n_samples + i] = (cosn > 0.0f && r2 > 1e-12f && valid[i]) ? candela * cosn * inv_r * inv_r : 0.0f;
}

/* One shadow ray, for light l and sample s, written at index q of (3, n) / (n) outputs.
 * Origin: the sample moved off its surface by offset_ray_origin, on the side of the geometric
 * normal facing the light (Embree's tnear is 0, so the ray must not start within the error bound
 * of its own surface). The ray ends end_offset short of the light, so a light mounted flush on a
 * surface is not shadowed by that surface. Outputs are structure-of-arrays (3, n) floats, which
 * embreex reads as transposed (n, 3) views (it takes any strides); packed (n, 3) rows made every
 * store a scatter. Scene frame throughout, so the tracer needs no per-ray conversion. */
inline __attribute__((always_inline))
void shadow_ray(int l, int s, int q, int n, int n_samples, float bias,
                global const float *pos, global const float *geo, global const float *mag,
                global const float *light_pos, global float *org, global float *dir, global float *tfar)
{
    float px = pos[s], py = pos[n_samples + s], pz = pos[2 * n_samples + s];
    float gx = geo[s], gy = geo[n_samples + s], gz = geo[2 * n_samples + s];
    float xx = light_pos[4 * l], xy = light_pos[4 * l + 1], xz = light_pos[4 * l + 2];
    float side = (gx * (xx - px) + gy * (xy - py) + gz * (xz - pz)) >= 0.0f ? 1.0f : -1.0f;
    float ex, ey, ez, ox, oy, oz;
    position_error(px, py, pz, mag[s], &ex, &ey, &ez);
    offset_ray_origin(px, py, pz, ex, ey, ez, gx, gy, gz, side, bias, &ox, &oy, &oz);
    float dx = xx - ox, dy = xy - oy, dz = xz - oz;
    float len = IB_SQRT(dx * dx + dy * dy + dz * dz);
    float inv = 1.0f / len;
    org[q] = ox;
    org[n + q] = oy;
    org[2 * n + q] = oz;
    dir[q] = dx * inv;
    dir[n + q] = dy * inv;
    dir[2 * n + q] = dz * inv;
    tfar[q] = IB_FMAX(len - end_offset(xx, xy, xz, bias), 0.0f);
}

/* Shadow rays for a list of pair codes, pair[q] = light * n_samples + sample. bias: the fixed
 * origin offset in metres (--shadow-bias), or 0 for each sample's own error bound. */
kernel void shadow_rays(const int n_pairs, const int n_samples, const float bias,
                        global const int *pair,
                        global const float *pos,        /* (3, k) */
                        global const float *geo,        /* (3, k) unit geometric normals */
                        global const float *mag,        /* (k) triangle corner magnitudes, metres */
                        global const float *light_pos,  /* (L, 4) */
                        global float *org,              /* (3, n) */
                        global float *dir,              /* (3, n) */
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
    shadow_ray(l, s, q, n_pairs, n_samples, bias, pos, geo, mag, light_pos, org, dir, tfar);
}

/* Culling on the device, in three passes over the light-major pairs of the last contribution:
 * pair_flags marks each pair, count_flags counts the marks per block, the host's exclusive scan
 * of the counts places each block's rays, and compact_flags writes the codes of the marked pairs
 * in pair order, from which shadow_rays builds the rays. A block is ``block`` consecutive samples
 * of one light (a light's last block holds the rest), so the pair order, and with it the ray
 * order, is the light-major order of the pairs. The marks: 0 no ray (zero contribution: back-
 * facing, zero candela, invalid sample), 1 a shadow ray, 2 positive but proven unoccluded by
 * exact culling: clear[l * n_cull_blocks + block_of[s]] != 0 (see ies_bake/culling.py; all zeros
 * when it is off). The marks are one byte a pair, read contiguously by the two later passes:
 * counting and compacting straight from the float contributions, with their per-pair lookups of
 * ``clear``, took 38 ms a 7.4M-pair tile against 6 ms for these two and ~5 for the marking (PoCL). */
kernel void pair_flags(const int n_samples, const int n_cull_blocks,
                       global const float *contrib,     /* (L, k) */
                       global const int *block_of,      /* (k) exact-culling block of each sample */
                       global const int *clear,         /* (L, n_cull_blocks) proven unoccluded */
                       global uchar *flags)             /* (L, k) 0, 1 or 2 as above */
{
    /* 2-D range (sample, light), one pair per work-item. ``clear`` is int, not uchar: PoCL keeps
     * a gather of bytes scalar, which made this kernel 2.4x slower. */
    int i = get_global_id(0);
    int l = get_global_id(1);
    if (i >= n_samples)
        return;
    int p = l * n_samples + i;
    int mark = clear[l * n_cull_blocks + block_of[i]] != 0 ? 2 : 1;
    flags[p] = (uchar)(contrib[p] > 0.0f ? mark : 0);
}

/* Per block b (light b / n_groups, samples (b % n_groups) * block ...): the pairs marked 1
 * (rays) and 2 (rays exact culling saved). */
kernel void count_flags(const int n_blocks, const int n_groups, const int block, const int n_samples,
                        global const uchar *flags,      /* (L, k) */
                        global int *counts,             /* (n_blocks) rays */
                        global int *saved)              /* (n_blocks) rays not needed */
{
    int b = get_global_id(0);
    if (b >= n_blocks)
        return;
    int l = b / n_groups;
    int s0 = (b - l * n_groups) * block;
    int s1 = min(s0 + block, n_samples);
    global const uchar *f = flags + l * n_samples;
    int c = 0, kept = 0;
    for (int s = s0; s < s1; ++s) {
        int v = f[s];
        c += v & 1;
        kept += v >> 1;
    }
    counts[b] = c;
    saved[b] = kept;
}

/* The codes light * k + sample of the pairs marked 1 in blocks b0 .. b0 + n_blocks - 1, in pair
 * order: block b's go to code[base[b] - first ...]. One work-item per block; the rays are then
 * built from ``code`` by shadow_rays, whose one-ray-per-work-item loop vectorises (building
 * rays here, behind the data-dependent branch, measured 2.5x slower; building one for every
 * pair and scattering the marked ones, 3x). */
kernel void compact_flags(const int b0, const int n_blocks, const int n_groups, const int block,
                          const int n_samples, const int first,
                          global const uchar *flags,    /* (L, k) */
                          global const int *base,       /* (blocks of the tile) exclusive scan */
                          global int *code)             /* (rays of the blocks) */
{
    int w = get_global_id(0);
    if (w >= n_blocks)
        return;
    int b = b0 + w;
    int l = b / n_groups;
    int s0 = (b - l * n_groups) * block;
    int s1 = min(s0 + block, n_samples);
    int p0 = l * n_samples;
    int q = base[b] - first;
    for (int s = s0; s < s1; ++s) {
        if (flags[p0 + s] == 1)
            code[q++] = p0 + s;
    }
}

/* Per-texel irradiance: mean over the texel's valid samples of sum_l contrib * (multiplier * colour).
 * Samples are sorted by texel; texel t owns samples [start[t], start[t+1]). Occluded pairs were
 * zeroed by the host's tracing threads. out[t] = (R, G, B) lux and the coverage: the sum of the valid samples'
 * weights (covered texel fractions). */
kernel void accumulate(const int n_texels, const int n_samples, const int n_lights,
                       global const int *start,         /* (t + 1) */
                       global const uchar *valid,       /* (k) */
                       global const float *weight,      /* (k) covered fraction per sample */
                       global const float *contrib,     /* (L, k) */
                       global const float *light_rgb,   /* (L, 4) multiplier * colour */
                       global float *out)               /* (t, 4) */
{
    int t = get_global_id(0);
    if (t >= n_texels)
        return;
    int s0 = start[t];
    int s1 = start[t + 1];
    float r = 0.0f, g = 0.0f, b = 0.0f, count = 0.0f, cover = 0.0f;
    for (int s = s0; s < s1; ++s) {
        if (!valid[s])
            continue;
        count += 1.0f;
        cover += weight[s];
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
    out[4 * t + 3] = cover;
}

/* Per light group: accumulate's mean over the valid samples of texel t, of group g's lights only
 * (lights[start[g]] .. lights[start[g + 1] - 1], pack indices in increasing order, so each group
 * sums its lights in the order accumulate sums them for the total). 2-D range (t, g).
 * out (G, t, 4): R, G, B lux, 0. */
kernel void accumulate_groups(const int n_texels, const int n_samples,
                              global const int *start,         /* (t + 1) */
                              global const uchar *valid,       /* (k) */
                              global const float *contrib,     /* (L, k) */
                              global const float *light_rgb,   /* (L, 4) multiplier * colour */
                              global const int *group_start,   /* (G + 1) into group_lights */
                              global const int *group_lights,  /* (L) pack indices, group-major */
                              global float *out)               /* (G, t, 4) */
{
    int t = get_global_id(0);
    int g = get_global_id(1);
    if (t >= n_texels)
        return;
    int s0 = start[t];
    int s1 = start[t + 1];
    int j0 = group_start[g];
    int j1 = group_start[g + 1];
    float r = 0.0f, gr = 0.0f, b = 0.0f, count = 0.0f;
    for (int s = s0; s < s1; ++s) {
        if (!valid[s])
            continue;
        count += 1.0f;
        for (int j = j0; j < j1; ++j) {
            int l = group_lights[j];
            float c = contrib[l * n_samples + s];
            r += c * light_rgb[4 * l];
            gr += c * light_rgb[4 * l + 1];
            b += c * light_rgb[4 * l + 2];
        }
    }
    float inv = count > 0.0f ? 1.0f / count : 0.0f;
    int o = 4 * (g * n_texels + t);
    out[o] = r * inv;
    out[o + 1] = gr * inv;
    out[o + 2] = b * inv;
    out[o + 3] = 0.0f;
}

/* Inside-test rays (see visibility.inside for the rule): for listed samples sel[i] and directions
 * j0 .. j0 + m - 1 of the fixed hemisphere set, a ray from the sample moved off its surface by
 * offset_ray_origin (its own error bound, on the side of its unit geometric normal: the inside
 * offset), in the tangent frame of Duff et al. 2017 around that normal (the same frame and
 * direction set as the numpy twin). 2-D range (i, j); rays are stored direction-major,
 * q = j * n_sel + i, so consecutive rays share a direction and start at neighbouring samples
 * (coherent for Embree). Scene frame, as for shadow rays. */
kernel void inside_rays(const int n_sel, const int m, const int n_samples, const int j0,
                        global const int *sel,          /* (n_sel) sample indices */
                        global const float *pos,        /* (3, k) */
                        global const float *geo,        /* (3, k) unit geometric normals */
                        global const float *mag,        /* (k) triangle corner magnitudes, metres */
                        global const float *hemi,       /* (n_rays, 4) directions around +Z */
                        global float *org,              /* (3, m * n_sel) */
                        global float *dir)              /* (3, m * n_sel) */
{
    int i = get_global_id(0);
    int j = get_global_id(1);
    if (i >= n_sel)
        return;
    int s = sel[i];
    float nx = geo[s], ny = geo[n_samples + s], nz = geo[2 * n_samples + s];
    float la = hemi[4 * (j0 + j)], lb = hemi[4 * (j0 + j) + 1], lc = hemi[4 * (j0 + j) + 2];
    int q = j * n_sel + i;
    int n = m * n_sel;
    float px = pos[s], py = pos[n_samples + s], pz = pos[2 * n_samples + s];
    float ex, ey, ez, ox, oy, oz;
    position_error(px, py, pz, mag[s], &ex, &ey, &ez);
    offset_ray_origin(px, py, pz, ex, ey, ez, nx, ny, nz, 1.0f, 0.0f, &ox, &oy, &oz);
    org[q] = ox;
    org[n + q] = oy;
    org[2 * n + q] = oz;
    float dx, dy, dz;
    frame_to_world(nx, ny, nz, la, lb, lc, &dx, &dy, &dz);
    dir[q] = dx;
    dir[n + q] = dy;
    dir[2 * n + q] = dz;
}

/* Back-face votes of the m rays of each listed sample: a ray whose closest hit (prim >= 0) is a
 * triangle seen from behind (dot(ray, face normal) > 0) votes "inside". */
kernel void inside_votes(const int n_sel, const int m,
                         global const int *prim,        /* (m * n_sel) closest-hit triangle or -1 */
                         global const float *dir,       /* (3, m * n_sel) */
                         global const float *face,      /* (F, 4) unit face normals */
                         global int *votes)             /* (n_sel) */
{
    int i = get_global_id(0);
    if (i >= n_sel)
        return;
    int count = 0;
    int n = m * n_sel;
    for (int j = 0; j < m; ++j) {
        int q = j * n_sel + i;
        int f = prim[q];
        if (f >= 0 && dir[q] * face[4 * f] + dir[n + q] * face[4 * f + 1]
                          + dir[2 * n + q] * face[4 * f + 2] > 0.0f)
            count += 1;
    }
    votes[i] = count;
}
