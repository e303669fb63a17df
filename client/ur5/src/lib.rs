//! The UR5 bridge environment driver (paper §V, docs/reference.md "UR5 and RTDE").
//!
//! - [`rtde`]: the RTDE protocol (framing, recipes, data packages) and a blocking client.
//! - [`emulator`]: a protocol-faithful controller emulator (RTDE, secondary interface,
//!   FT300 stream) with a compliant-peg model and triggerable safety events.
//! - [`ft300`], [`mocap`]: the force-torque stream and the gripper pose source.
//! - [`config`]: the cell configuration file, validated at start-up.
//! - [`driver`]: [`Ur5Env`], the `transam_env::Environment` for a real (or emulated) cell.

pub mod config;
pub mod driver;
pub mod emulator;
pub mod ft300;
pub mod kinematics;
pub mod mocap;
pub mod peg;
pub mod rtde;
mod sync;
pub mod urscript;

pub use config::CellConfig;
pub use driver::Ur5Env;
