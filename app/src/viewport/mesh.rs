//! Unit meshes for the instanced pipelines: a cylinder (radius 1 around +Z, z in
//! [0, 1], with caps), a UV sphere (radius 1) and a cube ([-1, 1]³). Triangles are
//! counter-clockwise seen from outside (front faces), indices `u16`.

use super::gpu::MeshVertex;

/// CPU-side mesh.
#[derive(Clone, Debug, Default)]
pub struct MeshData {
    pub vertices: Vec<MeshVertex>,
    pub indices: Vec<u16>,
}

fn push(m: &mut MeshData, p: [f32; 3], n: [f32; 3]) -> u16 {
    let i = m.vertices.len() as u16;
    m.vertices.push(MeshVertex {
        position: p,
        normal: n,
    });
    i
}

/// Cylinder with `segments` sides and flat caps.
pub fn cylinder(segments: u16) -> MeshData {
    let mut m = MeshData::default();
    let seg = segments.max(3);
    for i in 0..=seg {
        let a = f32::from(i) / f32::from(seg) * std::f32::consts::TAU;
        let (s, c) = a.sin_cos();
        push(&mut m, [c, s, 0.0], [c, s, 0.0]);
        push(&mut m, [c, s, 1.0], [c, s, 0.0]);
    }
    for i in 0..seg {
        let b = 2 * i;
        m.indices
            .extend_from_slice(&[b, b + 2, b + 1, b + 1, b + 2, b + 3]);
    }
    for (z, nz) in [(0.0f32, -1.0f32), (1.0, 1.0)] {
        let centre = push(&mut m, [0.0, 0.0, z], [0.0, 0.0, nz]);
        let first = m.vertices.len() as u16;
        for i in 0..seg {
            let a = f32::from(i) / f32::from(seg) * std::f32::consts::TAU;
            let (s, c) = a.sin_cos();
            push(&mut m, [c, s, z], [0.0, 0.0, nz]);
        }
        for i in 0..seg {
            let p = first + i;
            let q = first + (i + 1) % seg;
            if nz > 0.0 {
                m.indices.extend_from_slice(&[centre, p, q]);
            } else {
                m.indices.extend_from_slice(&[centre, q, p]);
            }
        }
    }
    m
}

/// UV sphere with `slices` around Z and `stacks` from pole to pole.
pub fn sphere(slices: u16, stacks: u16) -> MeshData {
    let mut m = MeshData::default();
    let (sl, st) = (slices.max(3), stacks.max(2));
    for j in 0..=st {
        let v = f32::from(j) / f32::from(st) * std::f32::consts::PI;
        let (sv, cv) = v.sin_cos();
        for i in 0..=sl {
            let u = f32::from(i) / f32::from(sl) * std::f32::consts::TAU;
            let (su, cu) = u.sin_cos();
            let p = [sv * cu, sv * su, cv];
            push(&mut m, p, p);
        }
    }
    let row = sl + 1;
    for j in 0..st {
        for i in 0..sl {
            let a = j * row + i;
            let b = a + row;
            m.indices.extend_from_slice(&[a, b, a + 1, a + 1, b, b + 1]);
        }
    }
    m
}

/// Cube [-1, 1]³ with per-face normals.
pub fn cube() -> MeshData {
    let mut m = MeshData::default();
    let faces: [([f32; 3], [f32; 3], [f32; 3]); 6] = [
        ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]),
        ([-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]),
        ([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]),
        ([0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        ([0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]),
    ];
    for (n, u, v) in faces {
        let corner = |a: f32, b: f32| {
            [
                n[0] + a * u[0] + b * v[0],
                n[1] + a * u[1] + b * v[1],
                n[2] + a * u[2] + b * v[2],
            ]
        };
        let i0 = push(&mut m, corner(-1.0, -1.0), n);
        let i1 = push(&mut m, corner(1.0, -1.0), n);
        let i2 = push(&mut m, corner(1.0, 1.0), n);
        let i3 = push(&mut m, corner(-1.0, 1.0), n);
        m.indices.extend_from_slice(&[i0, i1, i2, i0, i2, i3]);
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
        [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
    }
    fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    }
    fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }

    /// Every non-degenerate triangle's winding normal points along its vertex normals
    /// (front faces are counter-clockwise from outside).
    fn check_winding(m: &MeshData) {
        assert_eq!(m.indices.len() % 3, 0);
        for t in m.indices.chunks(3) {
            let [a, b, c] = [t[0], t[1], t[2]].map(|i| m.vertices[usize::from(i)]);
            let n = cross(sub(b.position, a.position), sub(c.position, a.position));
            if dot(n, n) < 1e-10 {
                continue;
            }
            let avg = [
                a.normal[0] + b.normal[0] + c.normal[0],
                a.normal[1] + b.normal[1] + c.normal[1],
                a.normal[2] + b.normal[2] + c.normal[2],
            ];
            assert!(dot(n, avg) > 0.0, "triangle {t:?} faces inwards");
        }
    }

    #[test]
    fn meshes_face_outwards() {
        check_winding(&cylinder(12));
        check_winding(&sphere(12, 8));
        check_winding(&cube());
        assert_eq!(cube().indices.len(), 36);
    }

    #[test]
    fn sphere_vertices_on_unit_sphere() {
        for v in sphere(10, 6).vertices {
            assert!((dot(v.position, v.position) - 1.0).abs() < 1e-5);
        }
    }
}
