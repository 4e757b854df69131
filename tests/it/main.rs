//! The one integration-test binary: the detector on generated scenes, and the server.

mod detector;
mod server;
