//! Golden comparison of `mimic_core::kinematics` with the Pinocchio oracle
//! (`shared/oracles/kin_oracle.py`; files and commands in `tests/golden/README.md`):
//! frame placements to 1e-12, CoM, CoM Jacobian and frame Jacobians (LOCAL_WORLD_ALIGNED,
//! independent joints) to 1e-10, CoM in the sole frames with a sole as base.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test/bench code: a failure should panic with its message

use mimic_core::kinematics::{Base, JointVec, KinematicsScratch, RobotModel};
use mimic_core::spatial::Iso3;
use serde_json::Value;

fn golden(name: &str) -> Value {
    let path = format!("{}/../tests/golden/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap()
}

fn mat(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect()
}

/// `com_tol`: tolerance for CoM and CoM Jacobian (1e-10, or looser for the shipped NAO
/// golden whose finger links are misplaced, see `tests/golden/README.md`).
fn check_model(model: &RobotModel, g: &Value, label: &str, com_tol: f64) {
    let tm = g["total_mass"].as_f64().unwrap();
    assert!(
        (model.total_mass_kg() - tm).abs() < 1e-12,
        "{label}: mass {} vs {tm}",
        model.total_mass_kg()
    );
    // Same independent joints (the oracle lists them in URDF order).
    let indep: Vec<&str> = g["joint_names_indep"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(indep.len(), model.dof(), "{label}");
    for n in &indep {
        model.joint_index(n).unwrap();
    }
    let mut scratch = KinematicsScratch::new(model);
    let mut jf = model.new_frame_jacobian();
    let mut jc = model.new_com_jacobian();
    let configs = g["configs"].as_array().unwrap();
    assert!(configs.len() >= 4, "{label}");
    let (mut e_frame, mut e_com, mut e_jcom, mut e_jac) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for c in configs {
        let cname = c["name"].as_str().unwrap();
        let qmap = c["q_indep"].as_object().unwrap();
        let q = JointVec::from_named(
            model,
            qmap.iter().map(|(k, v)| (k.as_str(), v.as_f64().unwrap())),
        )
        .unwrap();
        model.forward_kinematics_fixed(&q, &mut scratch).unwrap();
        for (fname, t) in c["frames"].as_object().unwrap() {
            let f = model.frame_id(fname).unwrap();
            let h = scratch.placement(f).unwrap().to_homogeneous();
            let t = mat(t);
            for (r, row) in t.iter().enumerate() {
                for (k, &x) in row.iter().enumerate() {
                    let d = (h[(r, k)] - x).abs();
                    e_frame = e_frame.max(d);
                    assert!(
                        d < 1e-12,
                        "{label} {cname} frame {fname} ({r},{k}): {} vs {x}",
                        h[(r, k)]
                    );
                }
            }
        }
        let com = model.center_of_mass(&mut scratch).unwrap();
        for (k, x) in c["com"].as_array().unwrap().iter().enumerate() {
            let d = (com[k] - x.as_f64().unwrap()).abs();
            e_com = e_com.max(d);
            assert!(d < com_tol, "{label} {cname} com[{k}]: {} vs {x}", com[k]);
        }
        model.com_jacobian(&mut scratch, &mut jc).unwrap();
        let gj = mat(&c["Jcom_indep"]);
        for (r, row) in gj.iter().enumerate() {
            for (k, &x) in row.iter().enumerate() {
                let col = model.joint_index(indep[k]).unwrap();
                let d = (jc[(r, col)] - x).abs();
                e_jcom = e_jcom.max(d);
                assert!(
                    d < com_tol,
                    "{label} {cname} Jcom ({r},{}): {d:e}",
                    indep[k]
                );
            }
        }
        for (fname, j) in c["frame_jacobians_LWA"].as_object().unwrap() {
            let f = model.frame_id(fname).unwrap();
            model.frame_jacobian(&scratch, f, &mut jf).unwrap();
            for (r, row) in mat(&j["indep"]).iter().enumerate() {
                for (k, &x) in row.iter().enumerate() {
                    let col = model.joint_index(indep[k]).unwrap();
                    let d = (jf[(r, col)] - x).abs();
                    e_jac = e_jac.max(d);
                    assert!(
                        d < 1e-10,
                        "{label} {cname} J[{fname}] ({r},{}): {} vs {x}",
                        indep[k],
                        jf[(r, col)]
                    );
                }
            }
        }
        // CoM in the sole frame: hold the sole at the world origin.
        if let Some(cs) = c["com_in_sole"].as_object() {
            for (sole, v) in cs {
                let base = Base::new(model.frame_id(sole).unwrap(), Iso3::identity());
                model.forward_kinematics(&q, &base, &mut scratch).unwrap();
                let com = model.center_of_mass(&mut scratch).unwrap();
                for (k, x) in v.as_array().unwrap().iter().enumerate() {
                    assert!(
                        (com[k] - x.as_f64().unwrap()).abs() < com_tol,
                        "{label} {cname} com in {sole}"
                    );
                }
                let p = scratch.position_in_world(base.frame).unwrap();
                assert!(
                    p.norm() < 1e-14,
                    "{label}: base frame not at the origin: {p}"
                );
            }
        }
    }
    eprintln!("{label}: max |diff| frames {e_frame:.2e}, com {e_com:.2e}, Jcom {e_jcom:.2e}, frame J {e_jac:.2e}");
}

/// Shipped oracle output (`tests/golden/oracle/kin_nao.json`): frames and frame Jacobians
/// to 1e-12 / 1e-10. Its CoM is off by up to 5.6e-8 m because the oracle writes the angle
/// of NAO's continuous finger joints into the cosine slot of Pinocchio's (cos, sin)
/// configuration, which collapses the finger links' rotations; the fixed run below
/// checks the CoM to 1e-10.
#[test]
fn nao_v50_matches_shipped_pinocchio_golden() {
    let g = golden("oracle/kin_nao.json");
    let model = RobotModel::nao_v50().unwrap();
    assert_eq!(g["robot_name"].as_str().unwrap(), model.name());
    check_model(&model, &g, "NAO V50 (shipped)", 1e-7);
}

#[test]
fn nao_v50_matches_pinocchio() {
    let g = golden("kinematics/kin_nao_v50.json");
    let model = RobotModel::nao_v50().unwrap();
    assert_eq!(g["robot_name"].as_str().unwrap(), model.name());
    check_model(&model, &g, "NAO V50", 1e-10);
}

#[test]
fn nao_v40_matches_pinocchio() {
    let g = golden("kinematics/kin_nao_v40.json");
    let model = RobotModel::nao_v40().unwrap();
    assert_eq!(g["robot_name"].as_str().unwrap(), model.name());
    check_model(&model, &g, "NAO V40", 1e-10);
}

#[test]
fn op3_matches_pinocchio() {
    let g = golden("kinematics/kin_op3.json");
    let model = RobotModel::robotis_op3().unwrap();
    check_model(&model, &g, "OP3", 1e-10);
}

#[test]
fn nao_mimic_map_matches_oracle() {
    let g = golden("oracle/kin_nao.json");
    let model = RobotModel::nao_v50().unwrap();
    let mimics = g["mimics"].as_object().unwrap();
    for (name, v) in mimics {
        let v = v.as_array().unwrap();
        let j = model.urdf_joint(name).unwrap();
        let (idx, a, b) = j.coupling.linear_map().unwrap();
        assert_eq!(model.joint_names()[idx], v[0].as_str().unwrap(), "{name}");
        assert_eq!(a, v[1].as_f64().unwrap());
        assert_eq!(b, v[2].as_f64().unwrap());
    }
    assert_eq!(
        mimics.len(),
        model.joints().iter().filter(|j| j.mimic.is_some()).count()
    );
}
