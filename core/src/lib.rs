//! radlab-core: the pure heart of radlab.
//!
//! Everything here is deterministic and free of I/O beyond the byte buffers
//! and readers it is handed: no async, no clocks, no global RNG (randomness
//! comes from seeded generators passed in).
//!
//! - [`boreas`]: Boreas / Boreas-RT codecs (radar polar PNG, lidar `.bin`,
//!   pose CSVs, calibration, label files), pose interpolation and
//!   polar-to-Cartesian rendering.
//! - [`geometry`]: rigid transforms, boxes, rotated bird's-eye-view IoU.
//! - [`labels`]: radlab-json, the canonical label file.
//! - [`detection_upload`]: the body of `POST /sequences/{id}/detections`,
//!   parsed and validated (shared by the route, its fuzz target and tests).
//! - [`ros2`]: CDR codecs of the ROS 2 messages a bag carries, and Navtech's
//!   driver messages.
//! - [`lie`]: SE(3) exp/log, Jacobians and adjoint (STEAM convention).
//! - [`lidar_ops`]: lidar scan deskewing and multi-sweep accumulation.
//! - [`fusion`]: kernel box fusion of detector views and temporal refinement.
//! - [`tracking`]: the parameterised multi-object tracker (lidar offline, radar online).
//! - [`trajectory`]: GP trajectory refinement of lidar tracks.
//! - [`transfer`]: refined tracks to radar scans at the azimuth-crossing time.
//! - [`doppler`]: radar Doppler: ego velocity, undistortion, per-vehicle
//!   velocity prior.
//! - [`annotate`]: manual annotation: the time a drawn radar box holds and
//!   keyframe interpolation in the world frame.
//! - [`queue`]: the review queue's kinds and ranking: radar-only proposals,
//!   label risks, lidar and detector support.
//! - [`metrics`]: detection AP and tracking metrics (HOTA, CLEAR, Identity).
//! - [`sim`]: the Boreas-RT drive simulator with ground truth (and weather).
//! - `fuzzing` (cargo feature `fuzzing`): the fuzz harness of every decoder
//!   (used by `fuzz/` and `tests/fuzz_corpus.rs`).
//! - [`error`]: the crate's error type, naming the field at fault.
//!
//! Design notes for these modules: `docs/design/` at the repository root.

pub mod annotate;
pub mod boreas;
pub mod detection_upload;
pub mod doppler;
pub mod error;
pub mod fusion;
#[cfg(feature = "fuzzing")]
pub mod fuzzing;
pub mod geometry;
pub mod labels;
pub mod lidar_ops;
pub mod lie;
pub mod metrics;
pub mod queue;
pub mod ros2;
pub mod sim;
pub mod tracking;
pub mod trajectory;
pub mod transfer;

pub use error::{Error, Result};
