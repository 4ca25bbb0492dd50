//! Hostile weight files: arbitrary and mutated headers (declared lengths,
//! shapes, dtypes, offsets, metadata entries and grids) give a clear error,
//! never a panic, and no allocation beyond a small multiple of the file's
//! real size; paths that are not regular files, or too large, are refused
//! before reading with an error naming them.

mod hostile_files;

use std::path::{Path, PathBuf};

use common::geometry::GridSpec;
use hostile_files::{
    Template, allocation_bound, hostile_file, hostile_grid_entries, largest_allocation_during,
    with_grid,
};
use network::metadata;
use network::model::ParamsError;
use network::model::TENSOR_NAMES;
use network::weight_file::{self, CHANNEL_ORDER, FORMAT_VERSION, WeightFileError};
use proptest::prelude::*;
use runtime::atomic_file::ReadError;
use test_support::tiny_grid;

/// The layout of a valid weight file on [`grid`].
fn template() -> Template {
    let g = tiny_grid();
    let mut metadata: Vec<(String, String)> = [
        ("format", FORMAT_VERSION),
        ("channels", CHANNEL_ORDER),
        ("iteration", "5"),
        ("loss", "0.25"),
        ("seed", "3"),
        ("loss.positive_weight", "2"),
        ("loss.target_occupied", "behind"),
        ("note", "hostile_weight_files"),
    ]
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .to_vec();
    metadata.extend(
        metadata::grid_entries(&g)
            .into_iter()
            .map(|(k, v)| (k.to_string(), v)),
    );
    Template {
        tensors: TENSOR_NAMES
            .iter()
            .map(|n| n.to_string())
            .zip(network::model::model_shapes(&g))
            .collect(),
        metadata,
    }
}

/// Loads `bytes`, checking the allocation bound and that an error is one.
fn load_checked(bytes: &[u8]) -> Result<(), TestCaseError> {
    let (largest, result) = largest_allocation_during(|| weight_file::load_bytes(bytes));
    prop_assert!(
        largest <= allocation_bound(bytes.len()),
        "allocated {} bytes at once for a {}-byte file",
        largest,
        bytes.len()
    );
    match result {
        Ok((params, meta)) => {
            prop_assert!(meta.grid.validate().is_ok());
            prop_assert!(network::model::validate_params(&params, &meta.grid).is_ok());
        }
        Err(e) => prop_assert!(e.to_string().starts_with("Unable to"), "{}", e),
    }
    Ok(())
}

#[test]
fn the_template_is_a_valid_weight_file() {
    let (params, meta) = weight_file::load_bytes(&template().valid().bytes()).unwrap();
    assert_eq!(meta.grid, tiny_grid());
    assert!(params.tensors().iter().all(|t| t.iter().all(|&v| v == 1.0)));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(3000))]

    #[test]
    fn mutated_headers_are_refused_without_panic_or_outsized_allocation(
        spec in hostile_file(template()),
        grid_claim in proptest::option::weighted(0.3, hostile_grid_entries()),
    ) {
        let spec = match grid_claim {
            Some(entries) => with_grid(spec, entries),
            None => spec,
        };
        load_checked(&spec.bytes())?;
    }

    #[test]
    fn arbitrary_bytes_are_refused_without_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..512),
        declared in proptest::option::of(any::<u64>()),
    ) {
        let mut bytes = bytes;
        if let (Some(n), true) = (declared, bytes.len() >= 8) {
            bytes[..8].copy_from_slice(&n.to_le_bytes());
        }
        load_checked(&bytes)?;
    }
}

#[test]
fn a_small_file_claiming_the_largest_grid_is_refused_before_allocating_it() {
    let claim = GridSpec {
        width: 128,
        height: 128,
        robot_row: 100,
        robot_col: 64,
        resolution: 1.0,
    };
    let entries = metadata::grid_entries(&claim)
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
    let bytes = with_grid(template().valid(), entries).bytes();
    let (largest, result) = largest_allocation_during(|| weight_file::load_bytes(&bytes));
    assert!(
        matches!(
            result,
            Err(WeightFileError::Params(ParamsError::BeliefGrid {
                width: 128,
                height: 128,
                ..
            }))
        ),
        "{result:?}"
    );
    // The belief of that grid alone is 1 MiB; the file is 60 KB.
    assert!(largest <= allocation_bound(bytes.len()), "{largest}");
    assert!(largest < 16 * 128 * 128 * 4, "{largest}");
}

/// A fresh, empty directory for one test.
fn scratch_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("hostile-weights-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn a_bad_file_is_named_in_the_error() {
    let dir = scratch_dir("named");
    let valid = template().valid().bytes();
    for (name, bytes) in [
        (
            "garbage.safetensors",
            b"root:x:0:0:root:/root:/bin/bash\n".to_vec(),
        ),
        ("cut.safetensors", valid[..valid.len() / 2].to_vec()),
    ] {
        let path = dir.join(name);
        std::fs::write(&path, bytes).unwrap();
        let e = weight_file::load(&path).unwrap_err();
        assert!(
            matches!(&e, WeightFileError::InFile { path: p, refused } if *p == path && matches!(**refused, WeightFileError::Format(_))),
            "{e}"
        );
        assert!(
            e.to_string().starts_with(&format!(
                "Unable to load the weights from {} since the bytes are not a valid safetensors file",
                path.display()
            )),
            "{e}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn fifos_devices_directories_and_huge_files_are_refused_before_reading() {
    let dir = scratch_dir("special");
    let fifo = dir.join("fifo.safetensors");
    let c_path = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c_path.as_ptr(), 0o600) }, 0);
    // Sparse: its size is claimed, not written.
    let huge = dir.join("huge.safetensors");
    std::fs::File::create(&huge)
        .unwrap()
        .set_len(weight_file::MAX_FILE_BYTES as u64 + 1)
        .unwrap();
    let cases = [
        (fifo, "it is a FIFO, not a regular file".to_string()),
        (
            PathBuf::from("/dev/zero"),
            "it is a character device, not a regular file".to_string(),
        ),
        (
            dir.clone(),
            "it is a directory, not a regular file".to_string(),
        ),
        (
            huge,
            format!(
                "it holds {} bytes, more than the limit of {}",
                weight_file::MAX_FILE_BYTES + 1,
                weight_file::MAX_FILE_BYTES
            ),
        ),
    ];
    for (path, why) in cases {
        let e = weight_file::load(&path).unwrap_err();
        assert!(
            matches!(&e, WeightFileError::Read { path: p, source: ReadError::NotRegular(_) | ReadError::TooLarge { .. } } if *p == path),
            "{e}"
        );
        assert_eq!(
            e.to_string(),
            format!(
                "Unable to read the weight file {} since {why}",
                path.display()
            )
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_largest_valid_file_is_within_the_limit() {
    let claim = GridSpec {
        width: 128,
        height: 128,
        robot_row: 100,
        robot_col: 64,
        resolution: 1.0,
    };
    let params = network::model::Params::init(&claim, 1);
    let meta = weight_file::WeightFileMeta {
        iteration: u64::MAX,
        loss: f32::MAX,
        seed: u64::MAX,
        positive_weight: 1.0,
        target_occupied: network::loss::TargetOccupied::Behind,
        grid: claim,
        note: "n".repeat(100_000),
    };
    let bytes = weight_file::to_bytes(&params, &meta).unwrap();
    assert!(bytes.len() <= weight_file::MAX_FILE_BYTES);
    let too_long = weight_file::WeightFileMeta {
        note: "n".repeat(weight_file::MAX_HEADER_BYTES + 1),
        ..meta
    };
    assert!(matches!(
        weight_file::to_bytes(&params, &too_long),
        Err(WeightFileError::TooLarge(_))
    ));
}
