//! The Deep Tracking network: shapes and parameters ([`model`]), the plain
//! reference implementation ([`mod@reference`]), the SIMD layer kernels
//! ([`kernels`]), the fast, allocation-free forward step ([`forward`]), the
//! training objective ([`loss`]) and back-propagation through time
//! ([`backward`]).
pub mod backward;
pub mod forward;
pub mod kernels;
pub mod loss;
pub mod model;
pub mod reference;
