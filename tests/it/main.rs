//! The workspace's one integration-test binary (one binary: linking is the slow
//! part on small machines). Each module is one capability.

mod app_rules;
mod bench;
mod chaos;
mod cli;
mod common;
mod corpus;
mod delay;
mod figures;
mod foxglove;
mod hosts;
mod impair;
mod memory;
mod method;
mod pace;
mod python;
mod record;
mod ros2;
mod secure;
mod trees;
mod vision;
mod zenoh;
