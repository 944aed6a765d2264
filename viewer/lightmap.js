// MOZ_lightmap for three.js' GLTFLoader: material.lightMap from the extension's texture.
//
// A Radiosity Baker .glb carries, on every baked material,
//   "MOZ_lightmap": { "index": T, "texCoord": 1, "intensity": k }
// where texture T is 8-bit sRGB and texel * k is the irradiance E. three.js adds
// lightMap * lightMapIntensity to the irradiance of its diffuse term (E * albedo / pi), so
// the texture is read as sRGB, on uv channel texCoord (TEXCOORD_1 is three.js' uv1), with
// lightMapIntensity = k. KHR_texture_transform on the reference is applied by assignTexture.
//
//   import { MozLightmapPlugin } from './lightmap.js';
//   loader.register((parser) => new MozLightmapPlugin(parser));
import { SRGBColorSpace, ShaderChunk, Vector3 } from 'three';

export const MOZ_LIGHTMAP = 'MOZ_lightmap';

export class MozLightmapPlugin {
  constructor(parser) {
    this.parser = parser;
    this.name = MOZ_LIGHTMAP;
  }

  extendMaterialParams(materialIndex, materialParams) {
    const def = this.parser.json.materials[materialIndex];
    const ext = def.extensions && def.extensions[MOZ_LIGHTMAP];
    if (!ext) return Promise.resolve();
    materialParams.lightMapIntensity = ext.intensity === undefined ? 1.0 : ext.intensity;
    const ref = { index: ext.index, texCoord: ext.texCoord === undefined ? 0 : ext.texCoord,
                  extensions: ext.extensions };
    return this.parser.assignTexture(materialParams, 'lightMap', ref, SRGBColorSpace);
  }
}

// RADIOSITY_BAKER_lightmap_sh: directional lightmaps. On a material,
//   { "textures": [Tx, Ty, Tz, Tr], "texCoord": 1 }
// all linear: Tx, Ty, Tz hold per colour q = 2 b - 1 along glTF's world axes, Tr holds r = b.
// With E0 the MOZ_lightmap irradiance and n0 the surface's own interpolated normal, the
// irradiance for the unit world normal n (normal maps included) is
// E(n) = E0 max(0, 1 + (q / r) . (n - n0)).
// The plugin scales three.js' lightmap read by that factor. `forceNormal` (a world vector)
// decodes every texel at that one normal instead (the tests' check of the axes).
export const SH_EXTENSION = 'RADIOSITY_BAKER_lightmap_sh';

const READ = 'vec3 lightMapIrradiance = lightMapTexel.rgb * lightMapIntensity;';
const DECODE = `${READ}
		vec3 shN = shForce > 0.5 ? normalize( shForceNormal )
			: transformDirectionByInverseViewMatrix( normal, viewMatrix );
		vec3 shD = shN - transformDirectionByInverseViewMatrix( nonPerturbedNormal, viewMatrix );
		vec3 shR = max( texture2D( shMapR, vLightMapUv ).rgb, vec3( 0.5 / 255.0 ) );
		vec3 shHx = ( texture2D( shMapX, vLightMapUv ).rgb * 2.0 - 1.0 ) / shR;
		vec3 shHy = ( texture2D( shMapY, vLightMapUv ).rgb * 2.0 - 1.0 ) / shR;
		vec3 shHz = ( texture2D( shMapZ, vLightMapUv ).rgb * 2.0 - 1.0 ) / shR;
		lightMapIrradiance *= max( vec3( 0.0 ), 1.0 + shHx * shD.x + shHy * shD.y + shHz * shD.z );`;

export class LightmapSHPlugin {
  constructor(parser, options = {}) {
    this.parser = parser;
    this.name = SH_EXTENSION;
    this.forceNormal = options.forceNormal || null;
  }

  async afterRoot(result) {
    const parser = this.parser;
    const jobs = [];
    result.scene.traverse((o) => {
      if (!o.isMesh) return;
      const ref = parser.associations.get(o.material);
      if (!ref || ref.materials === undefined) return;
      const def = parser.json.materials[ref.materials];
      const ext = def.extensions && def.extensions[SH_EXTENSION];
      if (ext && o.material.lightMap) jobs.push(this.apply(o.material, ext));
    });
    await Promise.all(jobs);
  }

  async apply(material, ext) {
    const maps = {};
    const names = ['x', 'y', 'z', 'r'];
    await Promise.all(ext.textures.map((index, i) => this.parser.assignTexture(
      maps, names[i], { index, texCoord: ext.texCoord })));
    const force = this.forceNormal;
    material.onBeforeCompile = (shader) => {
      shader.uniforms.shMapX = { value: maps.x };
      shader.uniforms.shMapY = { value: maps.y };
      shader.uniforms.shMapZ = { value: maps.z };
      shader.uniforms.shMapR = { value: maps.r };
      shader.uniforms.shForce = { value: force ? 1.0 : 0.0 };
      shader.uniforms.shForceNormal = { value: force ? new Vector3(...force) : new Vector3(0, 1, 0) };
      shader.fragmentShader = shader.fragmentShader
        .replace('#include <common>', `#include <common>
uniform sampler2D shMapX;
uniform sampler2D shMapY;
uniform sampler2D shMapZ;
uniform sampler2D shMapR;
uniform float shForce;
uniform vec3 shForceNormal;`)
        .replace('#include <lights_fragment_maps>',
                 ShaderChunk.lights_fragment_maps.replace(READ, DECODE));
    };
    material.customProgramCacheKey = () => `rb-sh-${force ? force.join(',') : 'n'}`;
    material.needsUpdate = true;
  }
}
