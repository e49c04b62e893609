//! Helpers shared by the integration tests: the skip rule ([`skip`]).
#![allow(dead_code)]

pub mod skip;

#[allow(unused_imports)]
pub use skip::{python, skip_or_fail};
