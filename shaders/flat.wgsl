// Unlit, vertex-coloured, alpha-blended triangles: support polygon, foot contact
// patches, ZMP/CoM traces and target footprints, drawn just above the ground.
// Needs common.wgsl prepended.

struct FlatVertex {
    @location(0) position: vec3<f32>,
    @location(1) color: vec4<f32>,
};

struct FlatOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world_pos: vec3<f32>,
    @location(1) color: vec4<f32>,
};

@vertex
fn vs_flat(v: FlatVertex) -> FlatOut {
    var out: FlatOut;
    out.clip = globals.view_proj * vec4<f32>(v.position, 1.0);
    out.world_pos = v.position;
    out.color = v.color;
    return out;
}

@fragment
fn fs_flat(in: FlatOut) -> @location(0) vec4<f32> {
    return vec4<f32>(srgb_encode(apply_fog(in.color.rgb, in.world_pos)), in.color.a);
}
