//! The registry the demo runs in-process, when the `embedded-registry` feature (on by
//! default) links the server. This is the client's only door to the server crate: a cell
//! built without the feature speaks the registry's API over HTTP and nothing else.

#[cfg(feature = "embedded-registry")]
pub use transam_registry::{StartError, embedded::EmbeddedRegistry as Embedded};

/// Stands in for the embedded registry in a build without it: no value of it exists.
#[cfg(not(feature = "embedded-registry"))]
pub enum Embedded {}

#[cfg(not(feature = "embedded-registry"))]
impl Embedded {
    pub fn base_url(&self) -> String {
        match *self {}
    }

    pub fn shutdown(self) -> Result<(), std::convert::Infallible> {
        match self {}
    }

    pub fn serve_until_ctrl_c(self) -> Result<(), std::convert::Infallible> {
        match self {}
    }
}
