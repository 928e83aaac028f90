//! Every WGSL shader the renderer builds parses and validates with naga (CPU only, no
//! GPU), has the entry points the pipelines name, and its `Globals` uniform has the
//! same size as the Rust `Globals` struct.

#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    reason = "test helpers outside #[test] fns: a failed setup fails the test"
)]

use mimic_workbench::viewport::gpu::Globals;
use mimic_workbench::viewport::renderer::{ALL_SHADERS, COMMON_WGSL};

fn parse(name: &str, src: &str) -> naga::Module {
    let module = naga::front::wgsl::parse_str(src)
        .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(src)));
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::default(),
    )
    .validate(&module)
    .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(src)));
    module
}

#[test]
fn all_shaders_validate() {
    assert_eq!(ALL_SHADERS.len(), 3);
    for (name, src) in ALL_SHADERS {
        parse(name, src);
    }
    // The common prelude is valid on its own too.
    parse("common.wgsl", COMMON_WGSL);
}

#[test]
fn entry_points_exist() {
    let expected: [(&str, &[&str]); 3] = [
        ("mesh.wgsl", &["vs_bone", "vs_sphere", "vs_box", "fs_mesh"]),
        ("ground.wgsl", &["vs_ground", "fs_ground"]),
        ("flat.wgsl", &["vs_flat", "fs_flat"]),
    ];
    for ((name, src), (ename, entries)) in ALL_SHADERS.iter().zip(expected) {
        assert_eq!(*name, ename);
        let m = parse(name, src);
        for e in entries {
            assert!(
                m.entry_points.iter().any(|ep| ep.name == *e),
                "{name} lacks entry point {e}"
            );
        }
    }
}

#[test]
fn globals_layout_matches_rust() {
    for (name, src) in ALL_SHADERS {
        let m = parse(name, src);
        let (_, ty) = m
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some("Globals"))
            .unwrap_or_else(|| panic!("{name} has no Globals"));
        let naga::TypeInner::Struct { span, members } = &ty.inner else {
            panic!("Globals is not a struct");
        };
        assert_eq!(
            *span as usize,
            std::mem::size_of::<Globals>(),
            "{name}: WGSL Globals size"
        );
        let names: Vec<_> = members.iter().filter_map(|m| m.name.clone()).collect();
        assert_eq!(
            names,
            [
                "view_proj",
                "eye",
                "light",
                "ground",
                "ground_color",
                "fog",
                "counts",
                "blobs"
            ]
        );
        let offsets: Vec<u32> = members.iter().map(|m| m.offset).collect();
        use std::mem::offset_of;
        let rust = [
            offset_of!(Globals, view_proj),
            offset_of!(Globals, eye),
            offset_of!(Globals, light),
            offset_of!(Globals, ground),
            offset_of!(Globals, ground_color),
            offset_of!(Globals, fog),
            offset_of!(Globals, counts),
            offset_of!(Globals, blobs),
        ]
        .map(|o| o as u32);
        assert_eq!(offsets, rust, "{name}: member offsets");
    }
}
