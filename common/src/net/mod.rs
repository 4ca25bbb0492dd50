//! The Deep Tracking network: shapes and parameters ([`model`]), the plain
//! reference implementation ([`mod@reference`]), the SIMD layer kernels
//! ([`kernels`]) and the fast, allocation-free forward step ([`forward`]).
pub mod forward;
pub mod kernels;
pub mod model;
pub mod reference;
