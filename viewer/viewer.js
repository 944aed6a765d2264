// Renders one frame of a .glb: its first camera (or a view of the whole scene when it has
// none), every material as loaded (MeshStandard / MeshPhysical) with its MOZ_lightmap, no
// lights or environment: what an engine shows of the baked light alone.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { LightmapSHPlugin, MozLightmapPlugin } from './lightmap.js';

const params = new URLSearchParams(location.search);
const width = parseInt(params.get('w') || '512', 10);
const height = parseInt(params.get('h') || '512', 10);

async function main() {
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(1);
  renderer.setSize(width, height);
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  renderer.toneMapping = THREE.NoToneMapping;
  renderer.setClearColor(0x000000, 1);
  document.body.appendChild(renderer.domElement);

  const loader = new GLTFLoader();
  loader.register((parser) => new MozLightmapPlugin(parser));
  // ?sh=1: the directional lightmaps (RADIOSITY_BAKER_lightmap_sh) where the file has them;
  // &force=x,y,z: every texel decoded at that one world normal (glTF axes)
  if (params.get('sh') === '1') {
    const force = params.get('force') ? params.get('force').split(',').map(Number) : null;
    loader.register((parser) => new LightmapSHPlugin(parser, { forceNormal: force }));
  }
  const gltf = await loader.loadAsync(params.get('glb'));
  const scene = gltf.scene;
  let lightmapped = 0;
  let meshes = 0;
  scene.traverse((o) => {
    if (o.isMesh) {
      meshes += 1;
      if (o.material.lightMap) lightmapped += 1;
    }
  });
  // ?diffuse=1: no specular lobe (three.js takes its share from the diffuse term), so each
  // material shows exactly its lightmap times its albedo
  if (params.get('diffuse') === '1') {
    scene.traverse((o) => {
      if (!o.isMesh) return;
      const m = o.material;
      const p = new THREE.MeshPhysicalMaterial({
        color: m.color, map: m.map, lightMap: m.lightMap, lightMapIntensity: m.lightMapIntensity,
        emissive: m.emissive, emissiveMap: m.emissiveMap, emissiveIntensity: m.emissiveIntensity,
        roughness: m.roughness, metalness: m.metalness, normalMap: m.normalMap, side: m.side,
        specularIntensity: 0.0 });
      if (m.onBeforeCompile) p.onBeforeCompile = m.onBeforeCompile;
      if (m.customProgramCacheKey) p.customProgramCacheKey = m.customProgramCacheKey;
      o.material = p;
    });
  }
  let camera = gltf.cameras[0];
  if (!camera) {
    const box = new THREE.Box3().setFromObject(scene);
    const c = box.getCenter(new THREE.Vector3());
    const r = box.getSize(new THREE.Vector3()).length();
    camera = new THREE.PerspectiveCamera(45, width / height, r / 100, r * 10);
    camera.position.copy(c).add(new THREE.Vector3(0, 0.3 * r, r));
    camera.lookAt(c);
  }
  camera.aspect = width / height;
  camera.updateProjectionMatrix();
  scene.updateMatrixWorld(true);
  renderer.render(scene, camera);
  let directional = 0;
  scene.traverse((o) => { if (o.isMesh && o.material.onBeforeCompile.toString().includes('shMapX')) directional += 1; });
  window.viewerStats = { meshes, lightmapped, directional, cameras: gltf.cameras.length,
                         renderer: renderer.getContext().getParameter(
                           renderer.getContext().VERSION) };
  window.viewerDone = true;
}

main().catch((e) => { window.viewerError = String(e && e.stack || e); });
