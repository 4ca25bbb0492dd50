//! Weight snapshots: the model's parameters as one `weights` topic message.
//!
//! [`write_snapshot`] fills a [`WeightsMsg`] in place (a loaned ~1 MB
//! shared-memory sample; never built on the stack) and [`read_snapshot`]
//! validates one and copies it into a [`Params`], without allocating when
//! the `Params` already has the grid's shape.

use std::mem::MaybeUninit;

use thiserror::Error;

use crate::model::{
    BELIEF, BELIEF_CHANNELS, PARAMETER_COUNT, Params, ParamsError, conv_shapes,
    first_non_finite_tensor, has_shapes, validate_params,
};
use common::geometry::{GridSpec, GridSpecError};
use common::msg::{GridGeometry, WeightsMsg};

#[derive(Debug, Clone, PartialEq, Error)]
pub enum SnapshotError {
    /// `parameter_count` is not [`PARAMETER_COUNT`]: another model.
    #[error(
        "Unable to accept weights snapshot v{version} since it carries {found} parameters, expected {PARAMETER_COUNT}"
    )]
    ParameterCount { version: u64, found: u32 },
    /// The snapshot's geometry is invalid.
    #[error("Unable to accept weights snapshot v{version} since its geometry is invalid: {source}")]
    Geometry { version: u64, source: GridSpecError },
    /// The snapshot is for another grid than the filter's.
    #[error(
        "Unable to accept weights snapshot v{version} since it is for grid {found:?}, not {expected:?}"
    )]
    WrongGrid {
        version: u64,
        found: GridSpec,
        expected: GridSpec,
    },
    /// The checksum does not match the contents: corrupted or torn.
    #[error(
        "Unable to accept weights snapshot v{version} since its checksum is {stored:#010x} but the contents give {computed:#010x}"
    )]
    Checksum {
        version: u64,
        stored: u32,
        computed: u32,
    },
    /// A value is NaN or infinite.
    #[error(
        "Unable to accept weights snapshot v{version} since tensor `{name}` holds {value} at index {index}"
    )]
    NonFinite {
        version: u64,
        name: &'static str,
        index: usize,
        value: f32,
    },
}

/// What a snapshot says about itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SnapshotInfo {
    pub version: u64,
    pub iteration: u64,
    pub loss: f32,
}

/// `belief`, as [`WeightsMsg::checksum`] documents. Converts through a small
/// stack buffer: portable to big-endian hosts and allocation-free.
fn snapshot_checksum(parameters: &[f32], belief: &[f32]) -> u32 {
    const CHUNK: usize = 1024;
    let mut hasher = crc32fast::Hasher::new();
    let mut buffer = [0u8; 4 * CHUNK];
    for values in parameters.chunks(CHUNK).chain(belief.chunks(CHUNK)) {
        for (dst, v) in buffer.chunks_exact_mut(4).zip(values) {
            dst.copy_from_slice(&v.to_le_bytes());
        }
        hasher.update(&buffer[..4 * values.len()]);
    }
    hasher.finalize()
}

/// The convolution part of a flat parameter vector, split into tensors in
/// [`TENSOR_NAMES`] order.
fn split_flat(mut flat: &[f32]) -> [&[f32]; 6] {
    let mut parts: [&[f32]; 6] = [&[]; 6];
    for (part, shape) in parts.iter_mut().zip(conv_shapes()) {
        let (head, tail) = flat.split_at(shape.len());
        *part = head;
        flat = tail;
    }
    parts
}

/// Fills a `weights` message in place (typically a loaned shared-memory
/// sample) and returns it initialised.
///
/// The whole message is zeroed first, so the unused tail of
/// `initial_belief` and the padding are defined bytes, then the fields are
/// written; nothing of its ~1 MB passes through the stack. Refuses
/// parameters that [`read_snapshot`] would refuse.
pub fn write_snapshot<'a>(
    dst: &'a mut MaybeUninit<WeightsMsg>,
    params: &Params,
    grid: &GridSpec,
    version: u64,
    iteration: u64,
    loss: f32,
) -> Result<&'a mut WeightsMsg, ParamsError> {
    validate_params(params, grid)?;
    // SAFETY: WeightsMsg is `repr(C)` integers and floats (no references,
    // no niches), so the all-zero bit pattern is a valid value; write_bytes
    // initialises every byte of it in place.
    let msg = unsafe {
        std::ptr::write_bytes(dst.as_mut_ptr(), 0, 1);
        dst.assume_init_mut()
    };
    msg.version = version;
    msg.iteration = iteration;
    msg.loss = loss;
    msg.geometry = GridGeometry::from(grid);
    msg.parameter_count = PARAMETER_COUNT as u32;
    let mut rest = &mut msg.parameters[..];
    for t in &params.tensors()[..BELIEF] {
        let (head, tail) = rest.split_at_mut(t.len());
        head.copy_from_slice(t);
        rest = tail;
    }
    let belief = params.tensors()[BELIEF];
    msg.initial_belief[..belief.len()].copy_from_slice(belief);
    msg.checksum = snapshot_checksum(&msg.parameters, &msg.initial_belief[..belief.len()]);
    Ok(msg)
}

/// Validates a `weights` message against the filter's grid and copies it
/// into `into`.
///
/// Checks, in order: parameter count, geometry (valid and equal to
/// `expected`), checksum, finite values. `into` is only written once all
/// checks passed, so on error it still holds the weights in use. If `into`
/// already has the grid's shapes nothing is allocated.
pub fn read_snapshot(
    msg: &WeightsMsg,
    expected: &GridSpec,
    into: &mut Params,
) -> Result<SnapshotInfo, SnapshotError> {
    let version = msg.version;
    if msg.parameter_count as usize != PARAMETER_COUNT {
        return Err(SnapshotError::ParameterCount {
            version,
            found: msg.parameter_count,
        });
    }
    let found = msg
        .geometry
        .spec()
        .map_err(|source| SnapshotError::Geometry { version, source })?;
    if found != *expected {
        return Err(SnapshotError::WrongGrid {
            version,
            found,
            expected: *expected,
        });
    }
    let parameters = &msg.parameters[..];
    let belief = &msg.initial_belief[..BELIEF_CHANNELS * found.cells()];
    let computed = snapshot_checksum(parameters, belief);
    if computed != msg.checksum {
        return Err(SnapshotError::Checksum {
            version,
            stored: msg.checksum,
            computed,
        });
    }
    let [a, b, c, d, e, f] = split_flat(parameters);
    if let Some((name, index, value)) = first_non_finite_tensor([a, b, c, d, e, f, belief]) {
        return Err(SnapshotError::NonFinite {
            version,
            name,
            index,
            value,
        });
    }
    if !has_shapes(into, expected) {
        *into = Params::zeros(expected);
    }
    into.set_flat_parameters(parameters);
    into.tensors_mut()[BELIEF].copy_from_slice(belief);
    Ok(SnapshotInfo {
        version,
        iteration: msg.iteration,
        loss: msg.loss,
    })
}
