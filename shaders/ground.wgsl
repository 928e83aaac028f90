// Ground plane z = 0: a square around the grid centre with minor/major grid lines
// (anti-aliased with screen-space derivatives), soft blob shadows of the bodies and a
// fade into the background. Needs common.wgsl prepended.

struct GroundOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world_pos: vec3<f32>,
};

@vertex
fn vs_ground(@builtin(vertex_index) index: u32) -> GroundOut {
    // Two triangles covering [-1, 1]^2.
    var corners = array<vec2<f32>, 6>(
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, 1.0),
    );
    let c = corners[index % 6u];
    let xy = globals.ground.xy + c * globals.ground.z;
    var out: GroundOut;
    out.world_pos = vec3<f32>(xy, 0.0);
    out.clip = globals.view_proj * vec4<f32>(out.world_pos, 1.0);
    return out;
}

fn grid_line(coord: vec2<f32>, cell: f32) -> f32 {
    let g = coord / cell;
    let d = fwidth(g);
    let a = abs(fract(g - 0.5) - 0.5) / max(d, vec2<f32>(1e-5));
    return 1.0 - min(min(a.x, a.y), 1.0);
}

@fragment
fn fs_ground(in: GroundOut) -> @location(0) vec4<f32> {
    let p = in.world_pos.xy;
    let cell = globals.ground.w;
    let minor = grid_line(p, cell);
    let major = grid_line(p, cell * 4.0);
    var c = globals.ground_color.rgb;
    let line_strength = globals.ground_color.a;
    c = mix(c, c * 1.9 + vec3<f32>(0.02), minor * line_strength * 0.5);
    c = mix(c, c * 2.6 + vec3<f32>(0.04), major * line_strength);
    // World axes through the origin: X reddish, Y greenish.
    let ax = fwidth(p);
    let on_x = 1.0 - min(abs(p.y) / max(ax.y * 1.5, 1e-5), 1.0);
    let on_y = 1.0 - min(abs(p.x) / max(ax.x * 1.5, 1e-5), 1.0);
    c = mix(c, vec3<f32>(0.45, 0.12, 0.10), on_x * 0.8);
    c = mix(c, vec3<f32>(0.10, 0.40, 0.12), on_y * 0.8);
    var shadow = 0.0;
    for (var i = 0u; i < min(globals.counts.x, MAX_BLOBS); i = i + 1u) {
        let b = globals.blobs[i];
        let r = max(b.z, 1e-4);
        let d = length(p - b.xy) / r;
        shadow = max(shadow, b.w * (1.0 - smoothstep(0.3, 1.0, d)));
    }
    c = c * (1.0 - shadow);
    // Fade the square's edge into the background.
    let edge = max(abs(p.x - globals.ground.x), abs(p.y - globals.ground.y)) / globals.ground.z;
    let fade = smoothstep(0.7, 1.0, edge);
    c = mix(apply_fog(c, in.world_pos), globals.fog.rgb, fade);
    return vec4<f32>(srgb_encode(c), 1.0);
}
