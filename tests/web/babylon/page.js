// The test harness around the README's showIesBake(): a fixed camera from the query string and
// read-outs for tests/test_babylon.py. Nothing here changes how the recipe draws a lightmap, except
// flip=0, which undoes the recipe's vertical flip on purpose so the test can prove that its
// orientation check notices, and tonemap=linear, which turns the tone map off (clip) so pixels
// can be compared with sRGB(albedo * E / pi * exposure); both also through babylonTest.set().
//   ?gltf=URL&camera=x,y,z&target=x,y,z&fov=deg (vertical)&ev=0&tonemap=neutral|linear&flip=1|0
(async () => {
  const q = new URLSearchParams(location.search);
  const setStatus = (s) => { document.body.dataset.status = s; };
  const vec = (name) => {
    const v = (q.get(name) || '').split(',').map(Number);
    if (v.length !== 3 || !v.every(Number.isFinite)) throw new Error(`?${name}= needs x,y,z`);
    return new BABYLON.Vector3(...v);
  };
  window.addEventListener('error', (e) => setStatus(`error: ${e.message}`));
  window.addEventListener('unhandledrejection', (e) => setStatus(`error: ${e.reason?.message || e.reason}`));
  try {
    if (typeof showIesBake !== 'function') throw new Error('recipe.js did not define showIesBake');
    const canvas = document.getElementById('canvas');
    const { engine, scene } = await showIesBake(canvas, q.get('gltf'), { ev: Number(q.get('ev') || 0), fflateUrl: 'fflate.js' });
    const camera = new BABYLON.UniversalCamera('pose', vec('camera'), scene);
    camera.setTarget(vec('target'));
    camera.fov = Number(q.get('fov') || 50) * Math.PI / 180;   // Babylon: vertical, radians
    camera.minZ = 0.01;
    camera.maxZ = 100;
    scene.activeCamera = camera;
    const lit = scene.meshes.filter((m) => m.material && m.material.lightmapTexture);
    const frames = async (n) => {
      await scene.whenReadyAsync();
      for (let i = 0; i < n; i++) await new Promise((r) => engine.onEndFrameObservable.addOnce(() => r()));
    };
    // tonemap: 'neutral' (the recipe's) or 'linear' (clip); flip: false undoes the recipe's flip
    const set = async ({ tonemap, flip } = {}) => {
      if (tonemap !== undefined) scene.imageProcessingConfiguration.toneMappingEnabled = tonemap !== 'linear';
      if (flip !== undefined) {
        for (const m of lit) {
          m.material.lightmapTexture.vScale = flip ? -1 : 1;
          m.material.lightmapTexture.vOffset = flip ? 1 : 0;
        }
      }
      await frames(3);
    };
    await set({ tonemap: q.get('tonemap') || undefined, flip: q.get('flip') === '0' ? false : undefined });
    window.babylonTest = {
      version: BABYLON.Engine.Version,
      set,                        // resolves once the change is drawn
      // world point (glTF metres) -> [x, y] CSS pixels from the top-left, or null behind the camera
      project(p) {
        const w = engine.getRenderWidth(), h = engine.getRenderHeight();
        const s = BABYLON.Vector3.Project(new BABYLON.Vector3(...p), BABYLON.Matrix.Identity(),
                                          scene.getTransformMatrix(), camera.viewport.toGlobal(w, h));
        return s.z > 0 && s.z < 1 ? [s.x, s.y] : null;
      },
      // no surface between the camera and p
      visible(p) {
        const d = new BABYLON.Vector3(...p).subtract(camera.position);
        const len = d.length();
        const hit = scene.pickWithRay(new BABYLON.Ray(camera.position, d.normalize(), len));
        return !hit.hit || hit.distance > len - 0.01;
      },
      lightmaps: () => lit.map((m) => {
        const t = m.material.lightmapTexture, size = t.getSize();
        return { mesh: m.name, material: m.material.getClassName(), unlit: m.material.unlit,
                 useLightmapAsShadowmap: m.material.useLightmapAsShadowmap,
                 coordinatesIndex: t.coordinatesIndex, vScale: t.vScale, vOffset: t.vOffset, level: t.level,
                 width: size.width, height: size.height, albedo: m.material.albedoColor.asArray(),
                 exposure: scene.imageProcessingConfiguration.exposure,
                 toneMapping: scene.imageProcessingConfiguration.toneMappingEnabled };
      }),
    };
    setStatus('ready');
  } catch (e) {
    setStatus(`error: ${e && e.message ? e.message : e}`);
  }
})();
