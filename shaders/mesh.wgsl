// Instanced lit meshes: bones (unit cylinders stretched between two points), joint and
// marker spheres (unit spheres), robot link boxes (unit cubes, oriented and scaled).
// One shared fragment shader. Needs common.wgsl prepended.

struct MeshVertex {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
};

struct VsOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world_pos: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) color: vec4<f32>,
};

fn finish(world_pos: vec3<f32>, normal: vec3<f32>, color: vec4<f32>) -> VsOut {
    var out: VsOut;
    out.clip = globals.view_proj * vec4<f32>(world_pos, 1.0);
    out.world_pos = world_pos;
    out.normal = normal;
    out.color = color;
    return out;
}

// Unit cylinder: radius 1 around +Z, z from 0 to 1.
@vertex
fn vs_bone(
    v: MeshVertex,
    @location(2) start_radius: vec4<f32>,
    @location(3) end: vec4<f32>,
    @location(4) color: vec4<f32>,
) -> VsOut {
    let a = start_radius.xyz;
    let axis = end.xyz - a;
    let len = max(length(axis), 1e-6);
    let w = axis / len;
    var helper = vec3<f32>(0.0, 0.0, 1.0);
    if (abs(w.z) > 0.9) {
        helper = vec3<f32>(1.0, 0.0, 0.0);
    }
    let u = normalize(cross(helper, w));
    let t = cross(w, u);
    let r = start_radius.w;
    let p = a + (u * v.position.x + t * v.position.y) * r + axis * v.position.z;
    let n = normalize(u * v.normal.x + t * v.normal.y + w * v.normal.z);
    return finish(p, n, color);
}

// Unit sphere of radius 1 at the origin.
@vertex
fn vs_sphere(
    v: MeshVertex,
    @location(2) centre_radius: vec4<f32>,
    @location(3) color: vec4<f32>,
) -> VsOut {
    let p = centre_radius.xyz + v.position * centre_radius.w;
    return finish(p, v.normal, color);
}

// Unit cube from -1 to 1; axes carry the half extents in w.
@vertex
fn vs_box(
    v: MeshVertex,
    @location(2) axis_x: vec4<f32>,
    @location(3) axis_y: vec4<f32>,
    @location(4) axis_z: vec4<f32>,
    @location(5) centre: vec4<f32>,
    @location(6) color: vec4<f32>,
) -> VsOut {
    let local = v.position * vec3<f32>(axis_x.w, axis_y.w, axis_z.w);
    let p = centre.xyz + axis_x.xyz * local.x + axis_y.xyz * local.y + axis_z.xyz * local.z;
    let n = normalize(axis_x.xyz * v.normal.x + axis_y.xyz * v.normal.y + axis_z.xyz * v.normal.z);
    return finish(p, n, color);
}

@fragment
fn fs_mesh(in: VsOut) -> @location(0) vec4<f32> {
    let lit = shade(in.color.rgb, normalize(in.normal), in.world_pos);
    return vec4<f32>(srgb_encode(apply_fog(lit, in.world_pos)), in.color.a);
}
