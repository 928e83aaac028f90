//! # Which robot a loop drives
//!
//! [`Backend`] names the robot behind the loop the way the CLI (`mimic run --robot`), session
//! files (`backend = "sim"`) and the workbench's robot panel name it: `sim` (the
//! rapier-simulated NAO), `lola` (a NAO V6 through LoLA's default socket), `lola:PATH` (LoLA
//! on another socket) or `mock` (the in-process mock LoLA server behind the real LoLA
//! backend: no robot needed, LoLA's 12 ms cycle). One type parses and prints the name
//! ([`std::str::FromStr`], [`std::fmt::Display`], serde as that text, clap through `FromStr`),
//! picks the robot parameter layer ([`Backend::robot_layer`]) and opens the robot
//! ([`Backend::open`]).

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::robot::lola::{LolaBackend, LolaConfig};
use crate::robot::mock::{MockConfig, MockLolaServer};
use crate::robot::{JointArray, RobotError, RobotInterface};

/// The robot parameter layer of the LoLA backends (NAO V6's 12 ms cycle).
const LOLA_LAYER: (&str, &str) = (
    "assets/params/lola.toml",
    include_str!("../../../assets/params/lola.toml"),
);

/// The robot parameter layer of the simulated NAO.
const SIM_LAYER: (&str, &str) = (
    "assets/params/sim.toml",
    include_str!("../../../assets/params/sim.toml"),
);

/// Which robot the loop drives.
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash)]
pub enum Backend {
    /// The rapier-simulated NAO (desktop builds; the robot build leaves it out).
    #[default]
    Sim,
    /// A NAO through LoLA (`None`: LoLA's default socket path, `/tmp/robocup`).
    Lola(Option<PathBuf>),
    /// The in-process mock LoLA server behind the real LoLA backend.
    MockLola,
}

/// Errors of naming or opening a backend.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    /// The text names no backend.
    #[error("unknown robot backend {text:?} (expected sim, lola, lola:PATH or mock)")]
    Unknown {
        /// The text given.
        text: String,
    },
    /// This build leaves the backend out (the robot build has no simulator).
    #[error(
        "the {what} is not in this build of mimic (built without the cargo feature \
         `{feature}`; the robot build has no simulator)"
    )]
    NotBuiltIn {
        /// What is missing.
        what: &'static str,
        /// The cargo feature that brings it.
        feature: &'static str,
    },
    /// The simulated NAO could not be built.
    #[cfg(feature = "sim")]
    #[error("cannot start the simulated NAO")]
    Sim {
        /// Why.
        #[source]
        source: crate::sim::SimError,
    },
    /// The mock LoLA server could not start.
    #[error("cannot start the mock LoLA server on {}", socket.display())]
    Mock {
        /// Its socket.
        socket: PathBuf,
        /// Why.
        #[source]
        source: RobotError,
    },
    /// LoLA could not be reached.
    #[error("cannot connect to LoLA on {}", socket.display())]
    Lola {
        /// The socket.
        socket: PathBuf,
        /// Why.
        #[source]
        source: RobotError,
    },
}

/// The robot a backend opened, by its concrete type (the workbench reads the simulator's
/// ground truth for its view).
pub enum OpenedRobot {
    /// The simulated NAO.
    #[cfg(feature = "sim")]
    Sim(Box<crate::sim::SimulatedNao>),
    /// A LoLA connection (to a NAO or to the mock server).
    Lola(Box<LolaBackend>),
}

impl OpenedRobot {
    /// The robot behind the capability trait the loop drives.
    pub fn into_interface(self) -> Box<dyn RobotInterface> {
        match self {
            #[cfg(feature = "sim")]
            OpenedRobot::Sim(sim) => sim,
            OpenedRobot::Lola(lola) => lola,
        }
    }
}

/// An opened backend: the robot, and the mock LoLA server behind it (kept alive as long as
/// the robot is used; `None` for the other backends).
pub struct Opened {
    /// The robot.
    pub robot: OpenedRobot,
    /// The mock server of [`Backend::MockLola`].
    pub mock: Option<MockLolaServer>,
}

impl Backend {
    /// Short name for people (`simulated NAO`, `LoLA`, `mock LoLA`).
    pub fn label(&self) -> &'static str {
        match self {
            Backend::Sim => "simulated NAO",
            Backend::Lola(_) => "LoLA",
            Backend::MockLola => "mock LoLA",
        }
    }

    /// Whether this is the simulated NAO (paced to the wall clock for live sources, measured
    /// against its ground truth).
    pub fn is_sim(&self) -> bool {
        matches!(self, Backend::Sim)
    }

    /// The robot parameter layer, as `(name, TOML text)`: the shipped `assets/params/sim.toml`
    /// for the simulator, `assets/params/lola.toml` for LoLA and the mock (which runs LoLA's
    /// 12 ms cycle).
    pub fn robot_layer(&self) -> (&'static str, &'static str) {
        match self {
            Backend::Sim => SIM_LAYER,
            Backend::Lola(_) | Backend::MockLola => LOLA_LAYER,
        }
    }

    /// Opens the robot. `stand_pose_rad` is the mock server's initial joint position (the
    /// pipeline's stand pose, so a mock run starts standing).
    pub fn open(&self, stand_pose_rad: &JointArray) -> Result<Opened, BackendError> {
        match self {
            Backend::Sim => open_sim(),
            Backend::Lola(path) => {
                let config = match path {
                    Some(p) => LolaConfig::with_socket_path(p),
                    None => LolaConfig::default(),
                };
                let socket = config.socket_path.clone();
                let lola = LolaBackend::connect(config)
                    .map_err(|source| BackendError::Lola { socket, source })?;
                Ok(Opened {
                    robot: OpenedRobot::Lola(Box::new(lola)),
                    mock: None,
                })
            }
            Backend::MockLola => {
                let socket = mock_socket_path();
                let mut config = MockConfig::new(&socket);
                config.initial_position_rad = *stand_pose_rad;
                let server =
                    MockLolaServer::start(config).map_err(|source| BackendError::Mock {
                        socket: socket.clone(),
                        source,
                    })?;
                let lola = LolaBackend::connect(LolaConfig::with_socket_path(&socket))
                    .map_err(|source| BackendError::Lola { socket, source })?;
                Ok(Opened {
                    robot: OpenedRobot::Lola(Box::new(lola)),
                    mock: Some(server),
                })
            }
        }
    }
}

#[cfg(feature = "sim")]
fn open_sim() -> Result<Opened, BackendError> {
    let sim = crate::sim::SimulatedNao::nao_v50(crate::sim::SimConfig::default())
        .map_err(|source| BackendError::Sim { source })?;
    Ok(Opened {
        robot: OpenedRobot::Sim(Box::new(sim)),
        mock: None,
    })
}

#[cfg(not(feature = "sim"))]
fn open_sim() -> Result<Opened, BackendError> {
    Err(BackendError::NotBuiltIn {
        what: "simulated NAO",
        feature: "sim",
    })
}

/// A socket path of its own for each mock server of this process (parallel tests run several).
fn mock_socket_path() -> PathBuf {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    std::env::temp_dir().join(format!("mimic-mock-{}-{n}.sock", std::process::id()))
}

impl FromStr for Backend {
    type Err = BackendError;

    /// Parses `sim`, `lola`, `lola:PATH` or `mock`.
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        match text {
            "sim" => Ok(Backend::Sim),
            "lola" => Ok(Backend::Lola(None)),
            "mock" => Ok(Backend::MockLola),
            other => match other.strip_prefix("lola:") {
                Some(p) if !p.is_empty() => Ok(Backend::Lola(Some(PathBuf::from(p)))),
                _ => Err(BackendError::Unknown {
                    text: other.to_owned(),
                }),
            },
        }
    }
}

impl fmt::Display for Backend {
    /// The name [`Backend::from_str`] reads back.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Backend::Sim => f.write_str("sim"),
            Backend::Lola(None) => f.write_str("lola"),
            Backend::Lola(Some(p)) => write!(f, "lola:{}", p.display()),
            Backend::MockLola => f.write_str("mock"),
        }
    }
}

impl Serialize for Backend {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Backend {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_print_back() {
        for (text, backend) in [
            ("sim", Backend::Sim),
            ("lola", Backend::Lola(None)),
            ("lola:/tmp/x", Backend::Lola(Some(PathBuf::from("/tmp/x")))),
            ("mock", Backend::MockLola),
        ] {
            assert_eq!(
                text.parse::<Backend>().ok(),
                Some(backend.clone()),
                "{text}"
            );
            assert_eq!(backend.to_string(), text);
        }
        for bad in ["lola:", "fly", "", "SIM"] {
            let e = bad.parse::<Backend>().unwrap_err();
            assert!(
                matches!(&e, BackendError::Unknown { text } if text == bad),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn serde_uses_the_name() {
        #[derive(Serialize, Deserialize, PartialEq, Debug)]
        struct S {
            backend: Backend,
        }
        let s = S {
            backend: Backend::Lola(Some(PathBuf::from("/run/lola.sock"))),
        };
        let text = toml::to_string(&s).unwrap();
        assert_eq!(text.trim(), r#"backend = "lola:/run/lola.sock""#);
        assert_eq!(toml::from_str::<S>(&text).unwrap(), s);
        let e = toml::from_str::<S>(r#"backend = "fly""#).unwrap_err();
        assert!(e.to_string().contains("unknown robot backend"), "{e}");
    }

    #[test]
    fn mock_socket_paths_are_unique_within_a_process() {
        // Regression: two `--robot mock` runs in one process (the parallel tests of
        // runtime_modes) shared `mimic-mock-PID.sock`, and the second failed with AddrInUse.
        let a = mock_socket_path();
        let b = mock_socket_path();
        assert_ne!(a, b);
        assert!(a
            .to_string_lossy()
            .contains(&format!("mimic-mock-{}-", std::process::id())));
    }

    #[test]
    fn a_missing_lola_socket_is_a_typed_error_naming_it() {
        let path = std::env::temp_dir().join(format!("mimic-no-lola-{}.sock", std::process::id()));
        let backend = Backend::Lola(Some(path.clone()));
        match backend.open(&[0.0; crate::robot::JOINT_COUNT]) {
            Err(BackendError::Lola { socket, .. }) => assert_eq!(socket, path),
            Err(e) => panic!("unexpected error {e}"),
            Ok(_) => panic!("connected to a socket that does not exist"),
        }
    }
}
