//! Recorded scans decoded onto a grid: the one path that `eval --recording`,
//! `validate --recording` and the trainer's recording source share, so a scan
//! one of them refuses is refused by all of them for the same reason.

use common::geometry::GridSpec;
use common::msg::ScanMsg;
use common::scan::{ScanDecoder, ScanError, ScanGeometry};
use thiserror::Error;

use crate::{RecordedScan, ToScanMsgError};

/// Why one recorded scan cannot be decoded onto the grid.
#[derive(Debug, Error)]
pub enum LoadScanError {
    /// The scan does not fit a [`ScanMsg`] (too many beams, say).
    #[error(transparent)]
    Message(#[from] ToScanMsgError),
    /// Its geometry gives no lookup table on the grid.
    #[error(transparent)]
    Geometry(#[from] ScanError),
}

/// Converts recorded scans to [`ScanMsg`]s in one reused buffer and keeps a
/// [`ScanDecoder`] set to the geometry of the latest one (files may change
/// geometry mid-stream; the table is rebuilt only when it does).
pub struct GridScans {
    grid: GridSpec,
    msg: Box<ScanMsg>,
    decoder: Option<ScanDecoder>,
}

impl GridScans {
    pub fn new(grid: &GridSpec) -> Self {
        Self {
            grid: *grid,
            // SAFETY: all-zero bytes are a valid ScanMsg (integers and floats only).
            msg: unsafe { Box::new_zeroed().assume_init() },
            decoder: None,
        }
    }

    /// `scan`, the `index`-th of its file, as a message (sequence number
    /// `index`), with the decoder set to its geometry.
    pub fn load(
        &mut self,
        scan: &RecordedScan,
        index: u64,
    ) -> Result<(&ScanMsg, &ScanDecoder), LoadScanError> {
        scan.to_scan_msg(index, index, &mut self.msg)?;
        let geometry = ScanGeometry::from(&*self.msg);
        match &mut self.decoder {
            Some(d) => d.ensure_geometry(&geometry)?,
            None => self.decoder = Some(ScanDecoder::new(&self.grid, &geometry)?),
        }
        let decoder = self.decoder.as_ref().expect("set just above");
        Ok((&self.msg, decoder))
    }
}
