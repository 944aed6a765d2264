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
import { SRGBColorSpace } from 'three';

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
