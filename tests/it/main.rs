//! The one integration-test binary. Each module covers one door or subsystem.

mod server;
