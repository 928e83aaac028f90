// Shared declarations of the Mimic workbench scene shaders.
//
// Conventions: world Z up, metres. Colours arrive in linear RGB; every fragment
// shader writes sRGB-encoded values into an Rgba8Unorm target (egui shows that
// texture as-is, and the headless snapshot writes its bytes to PNG unchanged).
// This file is prepended to mesh.wgsl, ground.wgsl and flat.wgsl (WGSL has no
// include); it must stay in sync with `viewport::gpu::Globals`.

const MAX_BLOBS: u32 = 16u;

struct Globals {
    view_proj: mat4x4<f32>,
    // xyz: eye position in the world; w: unused.
    eye: vec4<f32>,
    // xyz: unit vector towards the key light; w: ambient strength.
    light: vec4<f32>,
    // xy: grid centre; z: half size of the ground square; w: minor cell size.
    ground: vec4<f32>,
    // rgb: ground colour (linear); a: grid line strength.
    ground_color: vec4<f32>,
    // rgb: fog / background colour (linear); a: fog distance.
    fog: vec4<f32>,
    // x: number of blobs in use.
    counts: vec4<u32>,
    // Soft ground shadows: xy centre, z radius, w darkness (0..1).
    blobs: array<vec4<f32>, 16>,
};

@group(0) @binding(0) var<uniform> globals: Globals;

fn srgb_encode(c: vec3<f32>) -> vec3<f32> {
    let x = clamp(c, vec3<f32>(0.0), vec3<f32>(1.0));
    let lo = x * 12.92;
    let hi = 1.055 * pow(x, vec3<f32>(1.0 / 2.4)) - 0.055;
    return select(hi, lo, x <= vec3<f32>(0.0031308));
}

fn apply_fog(c: vec3<f32>, world_pos: vec3<f32>) -> vec3<f32> {
    let d = distance(world_pos, globals.eye.xyz);
    let f = clamp((d - globals.fog.a) / (globals.fog.a * 1.5), 0.0, 1.0);
    return mix(c, globals.fog.rgb, f * f);
}

// Key light, hemispheric ambient and a soft rim, in linear RGB.
fn shade(base: vec3<f32>, n: vec3<f32>, world_pos: vec3<f32>) -> vec3<f32> {
    let l = normalize(globals.light.xyz);
    let v = normalize(globals.eye.xyz - world_pos);
    let diffuse = max(dot(n, l), 0.0);
    let hemi = mix(0.55, 1.0, 0.5 + 0.5 * n.z);
    let h = normalize(l + v);
    let spec = pow(max(dot(n, h), 0.0), 32.0) * 0.25;
    let rim = pow(1.0 - max(dot(n, v), 0.0), 3.0) * 0.15;
    let ambient = globals.light.w * hemi;
    return base * (ambient + (1.0 - globals.light.w) * diffuse) + vec3<f32>(spec + rim);
}
