//! The Deep Tracking network: shapes and parameters ([`model`]), the plain
//! reference implementation ([`reference`]).
pub mod model;
pub mod reference;
