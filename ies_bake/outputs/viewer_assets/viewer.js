// ies_bake viewer: the baked glTF with each node's IESBAKE_lightmap EXR (irradiance, lux) in three.js.
// Written into every bake folder by ies_bake/outputs/viewer.py, which documents the manifest.
// Units: lightmaps are lux (lm/m^2) per colour channel; the "lit" view shows the radiance of a
// Lambertian surface, L = albedo * E / pi (cd/m^2), scaled by the exposure; the "lux" view maps
// the photopic lux (0.2126 R + 0.7152 G + 0.0722 B) to a colour on one log10 scale shared by every surface.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { EXRLoader } from 'three/addons/loaders/EXRLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const MANIFEST_URL = 'viewer/manifest.json';
const MID_GREY = 0.18;          // display-linear value that E = manifest.mid_grey_lux maps to at 0 EV
const MAX_GROUPS = 15;          // one texture unit each, plus the total, in the mixing pass
// EXRLoader stores the file's rows bottom-up (row 0 of its data is the image's last row, the GL
// convention) and sets flipY = false; glTF UV v = 0 is the image's top row, so the lightmap is
// flipped on upload. The browser test proves the orientation against the EXR.
const LIGHTMAP_FLIP_Y = true;
const TONE_MAPS = {
  neutral: THREE.NeutralToneMapping, aces: THREE.ACESFilmicToneMapping, agx: THREE.AgXToneMapping,
  reinhard: THREE.ReinhardToneMapping, linear: THREE.LinearToneMapping,
};

const $ = (id) => document.getElementById(id);
let failed = false;

function message(e) {
  if (e && e.message) return e.message;
  if (e && e.target && e.target.status) return `HTTP ${e.target.status}`;
  return String(e);
}

function fail(reason) {
  if (failed) return;
  failed = true;
  const text = message(reason).split('\n')[0];
  document.body.dataset.status = 'error: ' + text;
  $('message').textContent = 'error: ' + text;
  console.error('ies_bake viewer:', reason);
}
window.addEventListener('error', (e) => fail(e.error || e.message || 'script error'));
window.addEventListener('unhandledrejection', (e) => fail(e.reason || 'unhandled promise rejection'));

async function fetchJSON(url) {
  let r;
  try {
    r = await fetch(url, { cache: 'no-store' });
  } catch (e) {
    throw new Error(`${url}: cannot fetch (${message(e)}); open the viewer with "ies-bake view OUT", not from file://`);
  }
  if (!r.ok) throw new Error(`${url}: HTTP ${r.status} ${r.statusText}`);
  try {
    return await r.json();
  } catch (e) {
    throw new Error(`${url}: not valid JSON (${message(e)})`);
  }
}

// ---- query: ?camera=x,y,z&target=x,y,z&fov=deg&view=lit|lux&layer=..&ev=..&tonemap=..&g.<group>=f&flipy=0|1
const query = new URLSearchParams(location.search);
function vec3Param(name) {
  const s = query.get(name);
  if (s === null) return null;
  const v = s.split(',').map(Number);
  if (v.length !== 3 || !v.every(Number.isFinite)) throw new Error(`?${name}= needs x,y,z (metres), got "${s}"`);
  return v;
}
function numberParam(name, fallback, lo, hi) {
  const s = query.get(name);
  if (s === null) return fallback;
  const x = Number(s);
  if (!Number.isFinite(x) || x < lo || x > hi) throw new Error(`?${name}= needs a number in [${lo}, ${hi}], got "${s}"`);
  return x;
}

// ---- false colour: the manifest's sRGB stops, interpolated in sRGB, identical in GLSL and JS
function falseColour(stops, t) {
  const x = Math.min(Math.max(t, 0), 1) * (stops.length - 1);
  const i = Math.min(Math.floor(x), stops.length - 2);
  const f = x - i;
  return [0, 1, 2].map((k) => stops[i][k] * (1 - f) + stops[i + 1][k] * f);
}

function luxGLSL(n) {
  return `
uniform float iesbakeLogLo;
uniform float iesbakeLogHi;
uniform vec3 iesbakeStops[ ${n} ];
vec3 iesbakeFalseColour( vec3 e ) {
  float lux = dot( e, vec3( 0.2126, 0.7152, 0.0722 ) );   // photopic lux (ies_bake.analysis.stats)
  float t = clamp( ( log2( max( lux, 1e-30 ) ) * 0.30102999566 - iesbakeLogLo ) / ( iesbakeLogHi - iesbakeLogLo ), 0.0, 1.0 );
  float x = t * float( ${n - 1} );
  int i = int( min( floor( x ), float( ${n - 2} ) ) );
  vec3 c = mix( iesbakeStops[ i ], iesbakeStops[ i + 1 ], x - float( i ) );
  return sRGBTransferEOTF( vec4( c, 1.0 ) ).rgb;  // linear; the output stage encodes sRGB again
}
`;
}

function drawLegend(canvas, scale, stops) {
  const ctx = canvas.getContext('2d');
  const w = canvas.width, h = canvas.height, x0 = 10, x1 = w - 10, top = 4, barH = 16;
  ctx.clearRect(0, 0, w, h);
  for (let x = x0; x < x1; x++) {
    const c = falseColour(stops, (x - x0 + 0.5) / (x1 - x0));
    ctx.fillStyle = `rgb(${c.map((v) => Math.round(v * 255)).join(',')})`;
    ctx.fillRect(x, top, 1, barH);
  }
  ctx.strokeStyle = '#ddd';
  ctx.fillStyle = '#ddd';
  ctx.font = '11px system-ui, sans-serif';
  ctx.textAlign = 'center';
  const lo = Math.log10(scale.min), hi = Math.log10(scale.max);
  const label = (v) => (v >= 1000 ? `${v / 1000}k` : `${v}`);
  for (let k = Math.ceil(lo - 1e-9); k <= Math.floor(hi + 1e-9); k++) {
    const x = x0 + ((k - lo) / (hi - lo)) * (x1 - x0);
    ctx.beginPath(); ctx.moveTo(x + 0.5, top + barH); ctx.lineTo(x + 0.5, top + barH + 4); ctx.stroke();
    ctx.fillText(label(Number((10 ** k).toPrecision(3))), x, top + barH + 15);
  }
  ctx.textAlign = 'right';
  ctx.fillText('lux (log)', x1, h - 1);
}

// ---- light groups: total' = total + sum_g (f_g - 1) E_g, rendered into a half-float target
class GroupMixer {
  constructor(renderer, total, groups, texCoord, quad) {
    this.renderer = renderer;
    this.quad = quad;
    const { width, height } = total.image;
    this.target = new THREE.WebGLRenderTarget(width, height, {
      type: THREE.HalfFloatType, format: THREE.RGBAFormat, depthBuffer: false,
      minFilter: THREE.LinearFilter, magFilter: THREE.LinearFilter, generateMipmaps: false,
    });
    this.target.texture.channel = texCoord;
    const uniforms = { uTotal: { value: total }, uWeight: { value: groups.map(() => 0) } };
    let body = '';
    groups.forEach((g, i) => {
      uniforms[`uGroup${i}`] = { value: g };
      body += `  e += uWeight[ ${i} ] * texture2D( uGroup${i}, vUv ).rgb;\n`;
    });
    this.material = new THREE.ShaderMaterial({
      uniforms,
      vertexShader: 'varying vec2 vUv;\nvoid main() { vUv = uv; gl_Position = vec4( position.xy, 0.0, 1.0 ); }',
      fragmentShader: `varying vec2 vUv;\nuniform sampler2D uTotal;\nuniform float uWeight[ ${groups.length} ];\n` +
        groups.map((_, i) => `uniform sampler2D uGroup${i};\n`).join('') +
        `void main() {\n  vec3 e = texture2D( uTotal, vUv ).rgb;\n${body}  gl_FragColor = vec4( max( e, 0.0 ), 1.0 );\n}`,
      depthTest: false, depthWrite: false,
    });
  }
  update(factors) {
    this.material.uniforms.uWeight.value = factors.map((f) => f - 1);
    this.quad.mesh.material = this.material;
    this.renderer.setRenderTarget(this.target);
    this.renderer.render(this.quad.scene, this.quad.camera);
    this.renderer.setRenderTarget(null);
  }
}

// EXRLoader (r170) reads header strings up to a NUL without a bounds check, so a file cut short
// or corrupted in its header would hang the page; walk the attribute list first, bounded.
function checkExrHeader(buffer) {
  const b = new Uint8Array(buffer), dv = new DataView(buffer);
  if (b.length < 8 || dv.getUint32(0, true) !== 20000630) throw new Error('not an OpenEXR file');
  let p = 8;
  const string = () => {
    const start = p;
    while (p < b.length && b[p] !== 0) p++;
    if (p >= b.length) throw new Error('truncated or corrupt EXR header');
    p++;
    return p - start - 1;
  };
  for (let n = 0; n < 100000; n++) {
    if (string() === 0) return;            // an empty name ends the header
    string();                              // attribute type
    const size = p + 4 <= b.length ? dv.getInt32(p, true) : -1;
    if (size < 0 || p + 4 + size > b.length) throw new Error('truncated or corrupt EXR header');
    p += 4 + size;
  }
  throw new Error('corrupt EXR header (too many attributes)');
}

function nextFrame() {
  return new Promise((resolve) => requestAnimationFrame(() => resolve()));
}

async function main() {
  const manifest = await fetchJSON(MANIFEST_URL);
  if (manifest.format !== 'ies_bake viewer manifest') throw new Error(`${MANIFEST_URL}: not an ies_bake viewer manifest`);
  const layers = ['total', ...(manifest.layers || [])];
  const groups = manifest.light_groups || [];
  if (groups.length > MAX_GROUPS) throw new Error(`${groups.length} light groups: the viewer mixes at most ${MAX_GROUPS}`);
  const state = {
    view: query.get('view') || 'lit',
    layer: query.get('layer') || 'total',
    ev: numberParam('ev', manifest.default_ev || 0, -20, 20),
    tonemap: query.get('tonemap') || 'neutral',
    factors: groups.map((g) => numberParam(`g.${g}`, 1, 0, 10)),
  };
  const validate = (s) => {
    if (!['lit', 'lux'].includes(s.view)) throw new Error(`?view= must be lit or lux, got "${s.view}"`);
    if (!layers.includes(s.layer)) throw new Error(`?layer= must be one of ${layers.join(', ')}, got "${s.layer}"`);
    if (!(s.tonemap in TONE_MAPS)) throw new Error(`?tonemap= must be one of ${Object.keys(TONE_MAPS).join(', ')}`);
    if (!Number.isFinite(s.ev) || !s.factors.every((f) => Number.isFinite(f) && f >= 0)) throw new Error('bad exposure or group factor');
  };
  validate(state);
  const cameraParam = vec3Param('camera'), targetParam = vec3Param('target');
  const fov = numberParam('fov', 50, 5, 150);
  // ?flipy=0 shows every lightmap upside down on purpose: the browser test uses it to prove that
  // its orientation check notices a wrong flip
  const flipY = query.get('flipy') === null ? LIGHTMAP_FLIP_Y : query.get('flipy') !== '0';

  let renderer;
  try {
    renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  } catch (e) {
    throw new Error(`WebGL 2 is not available in this browser (${message(e)})`);
  }
  renderer.debug.onShaderError = (gl, program, vs, fs) => {
    fail(`shader compile error: ${gl.getProgramInfoLog(program) || gl.getShaderInfoLog(fs) || gl.getShaderInfoLog(vs)}`);
  };
  renderer.setPixelRatio(window.devicePixelRatio);
  renderer.setSize(window.innerWidth, window.innerHeight);
  renderer.setClearColor(0x1e1f22);
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  renderer.domElement.id = 'view3d';
  document.body.prepend(renderer.domElement);

  const gltfURL = new URL(manifest.gltf, location.href);
  const gltf = await new GLTFLoader().loadAsync(gltfURL.href).catch((e) => {
    throw new Error(`${manifest.gltf}: ${message(e)}`);
  });
  const { json, associations } = gltf.parser;
  const byNode = new Map((manifest.instances || []).map((inst) => [inst.node, inst]));

  // every node carrying IESBAKE_lightmap, with the meshes (primitives) that belong to it
  const targets = [];
  let unlit = 0;
  gltf.scene.traverse((obj) => {
    const a = associations.get(obj);
    if (!a || a.nodes === undefined) return;
    const meshes = [];
    const visit = (o, root) => {
      if (!root && (associations.get(o) || {}).nodes !== undefined) return;  // a child node
      if (o.isMesh) meshes.push(o);
      o.children.forEach((c) => visit(c, false));
    };
    visit(obj, true);
    if (!meshes.length) return;
    const ext = ((json.nodes[a.nodes] || {}).extensions || {}).IESBAKE_lightmap;
    if (!ext || typeof ext.uri !== 'string') {
      unlit += meshes.length;
      meshes.forEach((m) => { m.material = new THREE.MeshBasicMaterial({ color: 0x555555 }); });
      return;
    }
    targets.push({ node: a.nodes, ext, meshes, inst: byNode.get(a.nodes) });
  });
  if (!targets.length) throw new Error(`${manifest.gltf}: no node has an IESBAKE_lightmap extension`);

  const exr = new EXRLoader().setDataType(THREE.HalfFloatType);
  const parseExr = exr.parse.bind(exr);
  exr.parse = (buffer) => { checkExrHeader(buffer); return parseExr(buffer); };
  const loadLightmap = (url, label, texCoord) => exr.loadAsync(url).then((tex) => {
    tex.channel = texCoord;            // TEXCOORD_<texCoord>: three's uv1 for the usual 1
    tex.flipY = flipY;
    tex.colorSpace = THREE.LinearSRGBColorSpace;
    tex.needsUpdate = true;
    return tex;
  }, (e) => { throw new Error(`${label}: ${message(e)}`); });

  await Promise.all(targets.map(async (t) => {
    const texCoord = Number.isInteger(t.ext.texCoord) ? t.ext.texCoord : 0;
    t.texCoord = texCoord;
    t.textures = {};
    t.textures.total = await loadLightmap(new URL(t.ext.uri, gltfURL).href, t.ext.uri, texCoord);
    const extra = (t.inst && t.inst.layers) || {};
    for (const layer of layers.slice(1)) {
      if (!extra[layer]) throw new Error(`viewer/manifest.json: node ${t.node} has no "${layer}" lightmap`);
      t.textures[layer] = await loadLightmap(extra[layer], extra[layer], texCoord);
    }
    const groupURLs = (t.inst && t.inst.groups) || [];
    if (groupURLs.length !== groups.length) throw new Error(`viewer/manifest.json: node ${t.node} lists ${groupURLs.length} of ${groups.length} group lightmaps`);
    t.groups = [];
    for (const url of groupURLs) t.groups.push(await loadLightmap(url, url, texCoord));
  }));

  // materials: lit = MeshBasicMaterial's light map (albedo * E / pi), lux = the same light map
  // passed through the false-colour function instead
  const scale = manifest.lux_scale;
  const luxUniforms = {
    iesbakeLogLo: { value: Math.log10(scale.min) },
    iesbakeLogHi: { value: Math.log10(scale.max) },
    iesbakeStops: { value: manifest.colormap.srgb.map((c) => new THREE.Vector3(...c)) },
  };
  const luxCode = luxGLSL(manifest.colormap.srgb.length);
  const HOOK = 'vec3 outgoingLight = reflectedLight.indirectDiffuse;';
  for (const t of targets) {
    t.pairs = t.meshes.map((mesh) => {
      const src = mesh.material;       // glTF material, or GLTFLoader's default (white)
      const lit = new THREE.MeshBasicMaterial({
        color: src.color ? src.color.clone() : 0xffffff, map: src.map || null,
        vertexColors: !!src.vertexColors, side: src.side, transparent: !!src.transparent,
        opacity: src.opacity ?? 1, alphaTest: src.alphaTest || 0, alphaMap: src.alphaMap || null,
        lightMap: t.textures.total, lightMapIntensity: 1,
      });
      const lux = new THREE.MeshBasicMaterial({ side: src.side, lightMap: t.textures.total, toneMapped: false });
      lux.onBeforeCompile = (shader) => {
        if (!shader.fragmentShader.includes(HOOK)) throw new Error('three.js MeshBasicMaterial shader changed: no light map hook');
        Object.assign(shader.uniforms, luxUniforms);
        shader.fragmentShader = shader.fragmentShader
          .replace('void main() {', luxCode + 'void main() {')
          .replace(HOOK, 'vec3 outgoingLight = iesbakeFalseColour( lightMapTexel.rgb * lightMapIntensity );');
      };
      lux.customProgramCacheKey = () => 'iesbake-lux';
      return { mesh, lit, lux };
    });
  }

  // group mixing needs a renderable float target
  let mixing = groups.length > 0;
  if (mixing && !(renderer.extensions.has('EXT_color_buffer_float') || renderer.extensions.has('EXT_color_buffer_half_float'))) {
    mixing = false;
  }
  if (mixing) {
    const quad = { scene: new THREE.Scene(), camera: new THREE.OrthographicCamera(-1, 1, 1, -1, 0, 1) };
    quad.mesh = new THREE.Mesh(new THREE.PlaneGeometry(2, 2));
    quad.mesh.frustumCulled = false;
    quad.scene.add(quad.mesh);
    for (const t of targets) t.mixer = new GroupMixer(renderer, t.textures.total, t.groups, t.texCoord, quad);
  }

  // camera framed on the scene's bounds (metres, glTF +Y up)
  const scene = new THREE.Scene();
  scene.add(gltf.scene);
  const box = new THREE.Box3().setFromObject(gltf.scene);
  const center = box.getCenter(new THREE.Vector3());
  const radius = Math.max(box.getSize(new THREE.Vector3()).length() / 2, 1e-3);
  const camera = new THREE.PerspectiveCamera(fov, window.innerWidth / window.innerHeight, radius / 500, radius * 50);
  const distance = radius / Math.sin(THREE.MathUtils.degToRad(fov) / 2);
  camera.position.copy(center).addScaledVector(new THREE.Vector3(0.55, 0.8, 1.0).normalize(), distance);
  if (cameraParam) camera.position.set(...cameraParam);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.copy(targetParam ? new THREE.Vector3(...targetParam) : center);
  controls.update();

  let pending = false;
  const render = () => {
    renderer.render(scene, camera);
  };
  const requestRender = () => {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => { pending = false; render(); });
  };
  controls.addEventListener('change', requestRender);
  window.addEventListener('resize', () => {
    camera.aspect = window.innerWidth / window.innerHeight;
    camera.updateProjectionMatrix();
    renderer.setSize(window.innerWidth, window.innerHeight);
    requestRender();
  });

  // ---- UI
  $('scene-name').textContent = manifest.scene_name || '';
  const viewSel = $('view'), layerSel = $('layer'), evIn = $('ev'), tmSel = $('tonemap');
  if (layers.length > 1) {
    $('layer-row').hidden = false;
    layers.forEach((l) => layerSel.add(new Option(l, l)));
  }
  const sliders = [];
  if (groups.length) {
    const box = $('groups');
    box.hidden = false;
    box.append(Object.assign(document.createElement('div'), { textContent: 'light groups (dimmer)' }));
    groups.forEach((g, i) => {
      const label = document.createElement('label');
      const name = Object.assign(document.createElement('span'), { className: 'name', textContent: g, title: g });
      const input = Object.assign(document.createElement('input'), { type: 'range', min: 0, max: 2, step: 0.01 });
      const out = document.createElement('output');
      input.addEventListener('input', () => { state.factors[i] = Number(input.value); apply(); });
      label.append(name, input, out);
      box.append(label);
      sliders.push({ input, out });
    });
    box.append(Object.assign(document.createElement('div'), { className: 'note', id: 'groups-note' }));
  }
  const legend = $('legend');
  drawLegend(legend, scale, manifest.colormap.srgb);
  $('info').textContent = `${targets.length} lightmaps, three.js r${THREE.REVISION}` + (unlit ? `, ${unlit} meshes without a lightmap (grey)` : '');

  function apply() {
    viewSel.value = state.view;
    layerSel.value = state.layer;
    evIn.value = state.ev;
    tmSel.value = state.tonemap;
    $('ev-out').textContent = `${state.ev >= 0 ? '+' : ''}${state.ev} EV (mid grey = ${+(manifest.mid_grey_lux * 2 ** -state.ev).toPrecision(3)} lx on white)`;
    $('lit-controls').hidden = state.view !== 'lit';
    legend.hidden = state.view !== 'lux';
    const mix = mixing && state.layer === 'total' && state.factors.some((f) => f !== 1);
    sliders.forEach((s, i) => {
      s.input.value = state.factors[i];
      s.out.textContent = state.factors[i].toFixed(2);
      s.input.disabled = !mixing || state.layer !== 'total';
    });
    if (groups.length) {
      $('groups-note').textContent = !mixing ? 'group mixing needs EXT_color_buffer_float (not in this browser)'
        : state.layer !== 'total' ? 'groups mix the total layer only' : '';
    }
    for (const t of targets) {
      if (mix) t.mixer.update(state.factors);
      const map = mix ? t.mixer.target.texture : t.textures[state.layer];
      for (const p of t.pairs) {
        p.lit.lightMap = map;
        p.lux.lightMap = map;
        p.mesh.material = state.view === 'lux' ? p.lux : p.lit;
      }
    }
    renderer.toneMapping = TONE_MAPS[state.tonemap];
    // radiance of white at E = mid_grey_lux is mid_grey_lux / pi cd/m^2; that maps to MID_GREY at 0 EV
    renderer.toneMappingExposure = 2 ** state.ev * MID_GREY * Math.PI / manifest.mid_grey_lux;
    requestRender();
  }
  viewSel.addEventListener('change', () => { state.view = viewSel.value; apply(); });
  layerSel.addEventListener('change', () => { state.layer = layerSel.value; apply(); });
  evIn.addEventListener('input', () => { state.ev = Number(evIn.value); apply(); });
  tmSel.addEventListener('change', () => { state.tonemap = tmSel.value; apply(); });

  window.iesbake = {
    manifest,
    revision: THREE.REVISION,
    /** Screen position [x, y] in CSS pixels (top-left origin) of world point p (metres), or null behind the camera. */
    project(p) {
      camera.updateMatrixWorld();
      const v = new THREE.Vector3(...p).project(camera);
      if (!(v.z > -1 && v.z < 1)) return null;
      const r = renderer.domElement.getBoundingClientRect();
      return [r.left + ((v.x + 1) / 2) * r.width, r.top + ((1 - v.y) / 2) * r.height];
    },
    /** Whether world point p is the first surface the camera sees along its line of sight. */
    visible(p) {
      camera.updateMatrixWorld();
      const target = new THREE.Vector3(...p);
      const dir = target.clone().sub(camera.position);
      const dist = dir.length();
      const ray = new THREE.Raycaster(camera.position.clone(), dir.normalize(), 0, dist + radius * 1e-3);
      const hits = ray.intersectObject(gltf.scene, true);
      return hits.length > 0 && Math.abs(hits[0].distance - dist) < radius * 1e-3;
    },
    /** Change view / layer / ev / tonemap / groups ({name: factor}); resolves once drawn. */
    async set(options) {
      const next = { ...state, factors: [...state.factors] };
      for (const k of ['view', 'layer', 'ev', 'tonemap']) if (options[k] !== undefined) next[k] = options[k];
      for (const [g, f] of Object.entries(options.groups || {})) {
        const i = groups.indexOf(g);
        if (i < 0) throw new Error(`no light group "${g}"`);
        next.factors[i] = Number(f);
      }
      validate(next);
      Object.assign(state, next);
      apply();
      await nextFrame();
      await nextFrame();
      return this.state();
    },
    state() {
      return { ...state, factors: [...state.factors], exposure: renderer.toneMappingExposure, mixing };
    },
    /** What each lightmap texture was set up with (the recipe the README documents). */
    lightmaps() {
      return targets.map((t) => ({
        node: t.node, uri: t.ext.uri, channel: t.textures.total.channel, flipY: t.textures.total.flipY,
        width: t.textures.total.image.width, height: t.textures.total.image.height,
        material: t.pairs[0].lit.type, meshes: t.meshes.length,
      }));
    },
  };

  apply();
  render();
  await nextFrame();
  await nextFrame();
  if (!failed) document.body.dataset.status = 'ready';
}

main().catch(fail);
