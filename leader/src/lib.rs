//! What a leader computes: the polar model ([`model`]), the EKF ([`ekf`]), the
//! index ([`observability`]), the laws ([`control`], [`gramian`]), the governor
//! ([`governor`]), the view barrier ([`barrier`]), switching ([`supervisor`]), the
//! leader's profile ([`profile`]), one parent's pairs: views of a tick in, commands
//! out ([`pairs`]), and the leader's node sans IO ([`node`]). No IO, no clock.
#![warn(missing_docs)]

pub mod barrier;
pub mod control;
pub mod ekf;
pub mod governor;
pub mod gramian;
pub mod model;
pub mod node;
pub mod observability;
pub mod pairs;
pub mod profile;
pub mod supervisor;
