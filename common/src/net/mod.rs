//! The Deep Tracking network: shapes and parameters ([`model`]), the plain
//! reference implementation ([`reference`]), the training objective
//! ([`loss`]) and back-propagation through time ([`backward`]).
pub mod backward;
pub mod loss;
pub mod model;
pub mod reference;
