//! The one integration-test binary.

mod detector;
