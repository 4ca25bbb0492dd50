//! Weight files and weight snapshots: round trips, and every rejection with
//! an input crafted for it.

use std::collections::HashMap;
use std::fs;
use std::mem::MaybeUninit;
use std::path::{Path, PathBuf};

use common::geometry::GridSpec;
use common::msg::{GridGeometry, WeightsMsg};
use network::metadata::MetadataError;
use network::model::{PARAMETER_COUNT, Params, ParamsError, TENSOR_NAMES};
use network::snapshot::SnapshotError;
use network::weight_file::{self, CHANNEL_ORDER, FORMAT_VERSION, WeightFileError, WeightFileMeta};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use test_support::{allocations_during, boxed_filled};

// Counts allocator calls for `allocations_during`.
test_support::count_allocations!();

// ---- fixtures ----

fn odd_grid() -> GridSpec {
    GridSpec {
        width: 51,
        height: 51,
        resolution: 0.5,
        robot_row: 40,
        robot_col: 25,
    }
}

/// Initialised weights with a non-zero, seeded initial belief.
fn trained_like(grid: &GridSpec, seed: u64) -> Params {
    let mut params = Params::init(grid, seed);
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0xbe11ef);
    params
        .initial_belief
        .mapv_inplace(|_| rng.random_range(-3.0..3.0));
    params
}

fn meta(grid: &GridSpec) -> WeightFileMeta {
    WeightFileMeta {
        iteration: 48_213,
        loss: 0.123_456_79,
        seed: u64::MAX - 5,
        positive_weight: 2.5,
        target_occupied: network::loss::TargetOccupied::Behind,
        grid: *grid,
        note: "deeptrack train --seed 18446744073709551610 --optimiser adam \"quoted\" ünïcode"
            .to_string(),
    }
}

/// A fresh, empty directory for one test.
fn scratch_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("weights-{name}"));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

fn dir_entries(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

fn assert_bit_exact(a: &Params, b: &Params) {
    for (name, (x, y)) in TENSOR_NAMES.iter().zip(a.tensors().iter().zip(b.tensors())) {
        let xb: Vec<u32> = x.iter().map(|v| v.to_bits()).collect();
        let yb: Vec<u32> = y.iter().map(|v| v.to_bits()).collect();
        assert_eq!(xb, yb, "tensor {name}");
    }
    assert_eq!(a, b);
}

// ---- crafting files tensor by tensor ----

/// A weight file as raw parts, to be broken one way at a time.
struct Crafted {
    tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)>,
    metadata: Option<HashMap<String, String>>,
}

impl Crafted {
    /// The parts of a correct file for `params` on `grid`.
    fn valid(params: &Params, grid: &GridSpec) -> Self {
        let bytes = weight_file::to_bytes(params, &meta(grid)).unwrap();
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let tensors = TENSOR_NAMES
            .iter()
            .map(|&name| {
                let t = st.tensor(name).unwrap();
                (
                    name.to_string(),
                    t.dtype(),
                    t.shape().to_vec(),
                    t.data().to_vec(),
                )
            })
            .collect();
        Self {
            tensors,
            metadata: header.metadata().clone(),
        }
    }

    fn tensor_mut(&mut self, name: &str) -> &mut (String, Dtype, Vec<usize>, Vec<u8>) {
        self.tensors.iter_mut().find(|t| t.0 == name).unwrap()
    }

    fn set_meta(&mut self, key: &str, value: &str) {
        self.metadata
            .as_mut()
            .unwrap()
            .insert(key.to_string(), value.to_string());
    }

    fn bytes(&self) -> Vec<u8> {
        let views: Vec<(String, TensorView)> = self
            .tensors
            .iter()
            .map(|(name, dtype, shape, data)| {
                (
                    name.clone(),
                    TensorView::new(*dtype, shape.clone(), data).unwrap(),
                )
            })
            .collect();
        safetensors::serialize(views, self.metadata.clone()).unwrap()
    }

    fn load(&self) -> WeightFileError {
        weight_file::load_bytes(&self.bytes()).expect_err("crafted file must be rejected")
    }
}

fn f32_bytes(values: impl IntoIterator<Item = f32>) -> Vec<u8> {
    values.into_iter().flat_map(f32::to_le_bytes).collect()
}

// ---- files: round trip and layout ----

#[test]
fn save_then_load_is_bit_exact_including_metadata() {
    let dir = scratch_dir("round-trip");
    for grid in [GridSpec::default(), odd_grid()] {
        let params = trained_like(&grid, 42);
        let path = dir.join(format!("w{}.safetensors", grid.width));
        weight_file::save(&path, &params, &meta(&grid)).unwrap();
        let (loaded, loaded_meta) = weight_file::load(&path).unwrap();
        assert_bit_exact(&params, &loaded);
        assert_eq!(loaded_meta, meta(&grid));
        // load_bytes is the same decoder.
        let (from_bytes, _) = weight_file::load_bytes(&fs::read(&path).unwrap()).unwrap();
        assert_bit_exact(&params, &from_bytes);
    }
}

#[test]
fn files_use_pytorch_names_shapes_and_documented_metadata() {
    let grid = odd_grid();
    let params = trained_like(&grid, 1);
    let bytes = weight_file::to_bytes(&params, &meta(&grid)).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut names = st.names();
    names.sort_unstable();
    let mut expected_names = TENSOR_NAMES.to_vec();
    expected_names.sort_unstable();
    assert_eq!(names, expected_names);
    let shapes: [(&str, &[usize]); 7] = [
        ("encoder.weight", &[8, 2, 7, 7]),
        ("encoder.bias", &[8]),
        ("tracker.weight", &[16, 24, 5, 5]),
        ("tracker.bias", &[16]),
        ("decoder.weight", &[1, 16, 7, 7]),
        ("decoder.bias", &[1]),
        ("initial_belief", &[16, 51, 51]),
    ];
    for (name, shape) in shapes {
        let t = st.tensor(name).unwrap();
        assert_eq!(t.dtype(), Dtype::F32, "{name}");
        assert_eq!(t.shape(), shape, "{name}");
    }
    // Row-major, little-endian: element [o=3, i=1, ky=2, kx=5] of encoder.weight.
    let t = st.tensor("encoder.weight").unwrap();
    let flat = ((3 * 2 + 1) * 7 + 2) * 7 + 5;
    let b = &t.data()[4 * flat..4 * flat + 4];
    assert_eq!(
        f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
        params.encoder_weight[[3, 1, 2, 5]]
    );
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let m = header.metadata().as_ref().unwrap();
    let entry = |k: &str| m.get(k).map(String::as_str);
    assert_eq!(entry("format"), Some(FORMAT_VERSION));
    assert_eq!(entry("channels"), Some(CHANNEL_ORDER));
    assert_eq!(entry("grid.width"), Some("51"));
    assert_eq!(entry("grid.height"), Some("51"));
    assert_eq!(entry("grid.resolution"), Some("0.5"));
    assert_eq!(entry("grid.robot_row"), Some("40"));
    assert_eq!(entry("grid.robot_col"), Some("25"));
    assert_eq!(entry("iteration"), Some("48213"));
    assert_eq!(entry("seed"), Some("18446744073709551610"));
    assert_eq!(entry("loss").unwrap().parse::<f32>().unwrap(), 0.123_456_79);
    assert_eq!(entry("note"), Some(meta(&grid).note.as_str()));
    assert_eq!(entry("loss.positive_weight"), Some("2.5"));
    assert_eq!(entry("loss.target_occupied"), Some("behind"));
}

#[test]
fn the_note_and_the_positive_weight_are_optional_on_load() {
    let grid = GridSpec::default();
    let mut file = Crafted::valid(&trained_like(&grid, 2), &grid);
    file.metadata.as_mut().unwrap().remove("note");
    file.metadata
        .as_mut()
        .unwrap()
        .remove("loss.positive_weight");
    file.metadata
        .as_mut()
        .unwrap()
        .remove("loss.target_occupied");
    let (_, m) = weight_file::load_bytes(&file.bytes()).unwrap();
    assert_eq!(m.note, "");
    // Files from before the entries existed were trained with the plain loss.
    assert_eq!(
        (m.positive_weight, m.target_occupied),
        (1.0, network::loss::TargetOccupied::Official)
    );
}

#[test]
fn a_positive_weight_that_loading_would_reject_is_not_saved() {
    let grid = GridSpec::default();
    let dir = scratch_dir("bad-positive-weight");
    let path = dir.join("w.safetensors");
    for bad in [0.0, -3.0, f32::NAN, f32::INFINITY] {
        let m = WeightFileMeta {
            positive_weight: bad,
            ..meta(&grid)
        };
        let err = weight_file::save(&path, &trained_like(&grid, 3), &m).unwrap_err();
        assert!(
            matches!(&err, WeightFileError::Metadata(MetadataError::Bad { key, .. }) if *key == "loss.positive_weight"),
            "{bad}: {err}"
        );
        assert!(!path.exists(), "{bad}: nothing written");
    }
}

// ---- files: rejections ----

#[test]
fn missing_and_extra_tensors_are_rejected() {
    let grid = GridSpec::default();
    let params = trained_like(&grid, 3);
    for name in TENSOR_NAMES {
        let mut file = Crafted::valid(&params, &grid);
        file.tensors.retain(|t| t.0 != name);
        let err = file.load();
        assert!(
            matches!(err, WeightFileError::MissingTensor(n) if n == name),
            "{err}"
        );
        assert!(err.to_string().contains(name));
    }
    let mut file = Crafted::valid(&params, &grid);
    file.tensors.push((
        "optimizer.step".into(),
        Dtype::F32,
        vec![1],
        f32_bytes([1.0]),
    ));
    let err = file.load();
    assert!(
        matches!(&err, WeightFileError::UnexpectedTensor(n) if n == "optimizer.step"),
        "{err}"
    );
    assert!(err.to_string().contains("optimizer.step"));
}

#[test]
fn other_dtypes_are_rejected() {
    let grid = GridSpec::default();
    let params = trained_like(&grid, 4);
    for (dtype, bytes_per_value) in [
        (Dtype::F64, 8),
        (Dtype::F16, 2),
        (Dtype::BF16, 2),
        (Dtype::I32, 4),
    ] {
        let mut file = Crafted::valid(&params, &grid);
        let t = file.tensor_mut("tracker.weight");
        t.1 = dtype;
        t.3 = vec![0; 16 * 24 * 5 * 5 * bytes_per_value];
        let err = file.load();
        assert!(
            matches!(err, WeightFileError::WrongDtype { name: "tracker.weight", found } if found == dtype),
            "{err}"
        );
        assert!(err.to_string().contains("tracker.weight"), "{err}");
    }
}

#[test]
fn wrong_shapes_are_rejected_with_expected_and_found() {
    let grid = GridSpec::default();
    let params = trained_like(&grid, 5);
    let cases: [(&str, Vec<usize>); 4] = [
        ("encoder.weight", vec![8, 2, 5, 5]),
        ("tracker.weight", vec![16, 24, 25]), // same element count, other rank
        ("decoder.bias", vec![1, 1]),
        ("encoder.bias", vec![16]),
    ];
    for (name, shape) in cases {
        let mut file = Crafted::valid(&params, &grid);
        let t = file.tensor_mut(name);
        t.3 = vec![0; 4 * shape.iter().product::<usize>()];
        t.2 = shape.clone();
        let err = file.load();
        match &err {
            WeightFileError::Params(ParamsError::WrongShape {
                name: n,
                expected,
                found,
            }) => {
                assert_eq!(*n, name);
                assert_eq!(found, &shape);
                assert_ne!(expected, &shape);
            }
            other => panic!("{name}: {other}"),
        }
        let text = err.to_string();
        assert!(
            text.contains(name) && text.contains(&format!("{shape:?}")),
            "{text}"
        );
    }
}

#[test]
fn an_initial_belief_of_another_grid_is_rejected() {
    let grid = GridSpec::default();
    let mut file = Crafted::valid(&trained_like(&grid, 6), &grid);
    // The metadata says 51x51; the belief is 16x50x50.
    file.set_meta("grid.width", "51");
    file.set_meta("grid.height", "51");
    let err = file.load();
    assert!(
        matches!(
            &err,
            WeightFileError::Params(ParamsError::BeliefGrid { found, width: 51, height: 51 })
                if found == &[16, 50, 50]
        ),
        "{err}"
    );
    assert!(err.to_string().contains("initial_belief"));
}

#[test]
fn non_finite_values_are_rejected_with_tensor_and_index() {
    let grid = GridSpec::default();
    let params = trained_like(&grid, 7);
    for (name, index, value) in [
        ("tracker.bias", 3, f32::NAN),
        ("encoder.weight", 0, f32::INFINITY),
        ("initial_belief", 16 * 2500 - 1, f32::NEG_INFINITY),
    ] {
        let mut file = Crafted::valid(&params, &grid);
        let t = file.tensor_mut(name);
        t.3[4 * index..4 * index + 4].copy_from_slice(&value.to_le_bytes());
        let err = file.load();
        assert!(
            matches!(
                err,
                WeightFileError::Params(ParamsError::NonFinite { name: n, index: i, .. })
                    if n == name && i == index
            ),
            "{err}"
        );
        assert!(
            err.to_string()
                .contains(&format!("`{name}` holds {value} at index {index}"))
        );
    }
}

#[test]
fn bad_metadata_is_rejected() {
    let grid = GridSpec::default();
    let params = trained_like(&grid, 8);

    let mut file = Crafted::valid(&params, &grid);
    file.metadata = None;
    assert!(matches!(file.load(), WeightFileError::NoMetadata));

    for key in [
        "format",
        "channels",
        "grid.width",
        "grid.height",
        "grid.resolution",
        "grid.robot_row",
        "grid.robot_col",
        "iteration",
        "loss",
        "seed",
    ] {
        let mut file = Crafted::valid(&params, &grid);
        file.metadata.as_mut().unwrap().remove(key);
        let err = file.load();
        assert!(
            matches!(err, WeightFileError::Metadata(MetadataError::Missing(k)) if k == key),
            "{key}: {err}"
        );
        assert!(err.to_string().contains(key));
    }

    for (key, value) in [
        ("grid.width", "fifty"),
        ("grid.resolution", "1 m"),
        ("iteration", "-1"),
        ("seed", "0x10"),
        ("loss", ""),
        ("grid.robot_row", "45.0"),
        ("loss.positive_weight", "three"),
        ("loss.positive_weight", "0"),
        ("loss.positive_weight", "-1"),
        ("loss.positive_weight", "NaN"),
        ("loss.target_occupied", "thin"),
    ] {
        let mut file = Crafted::valid(&params, &grid);
        file.set_meta(key, value);
        let err = file.load();
        assert!(
            matches!(&err, WeightFileError::Metadata(MetadataError::Bad { key: k, value: v, .. }) if *k == key && v == value),
            "{key}: {err}"
        );
        assert!(err.to_string().contains(key));
    }

    let mut file = Crafted::valid(&params, &grid);
    file.set_meta("format", "deeptrack-weights/2");
    assert!(matches!(file.load(), WeightFileError::WrongFormat(f) if f == "deeptrack-weights/2"));

    let mut file = Crafted::valid(&params, &grid);
    file.set_meta("channels", "occupied,visible");
    assert!(
        matches!(file.load(), WeightFileError::WrongChannelOrder(c) if c == "occupied,visible")
    );

    let mut file = Crafted::valid(&params, &grid);
    file.set_meta("grid.robot_row", "50");
    assert!(matches!(
        file.load(),
        WeightFileError::Params(ParamsError::BadGrid(_))
    ));
}

#[test]
fn truncated_and_foreign_bytes_are_rejected() {
    let grid = GridSpec::default();
    let bytes = weight_file::to_bytes(&trained_like(&grid, 9), &meta(&grid)).unwrap();
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    for cut in [
        0,
        4,
        8,
        8 + header_len / 2,
        8 + header_len,
        bytes.len() / 2,
        bytes.len() - 1,
    ] {
        let err = weight_file::load_bytes(&bytes[..cut]).unwrap_err();
        assert!(
            matches!(err, WeightFileError::Format(_)),
            "cut at {cut}: {err}"
        );
        assert!(
            err.to_string()
                .starts_with("Unable to load the weights since")
        );
    }
    let mut longer = bytes.clone();
    longer.push(0);
    assert!(matches!(
        weight_file::load_bytes(&longer),
        Err(WeightFileError::Format(_))
    ));
    for foreign in [
        &b"PK\x03\x04 this is a zip"[..],
        b"\x89PNG\r\n\x1a\n",
        b"{}",
    ] {
        assert!(matches!(
            weight_file::load_bytes(foreign),
            Err(WeightFileError::Format(_))
        ));
    }
}

#[test]
fn unreadable_paths_are_named() {
    let path = scratch_dir("unreadable").join("nope.safetensors");
    let err = weight_file::load(&path).unwrap_err();
    assert!(matches!(&err, WeightFileError::Read { path: p, .. } if p == &path));
    assert!(err.to_string().contains("nope.safetensors"), "{err}");
}

// ---- files: atomic writes ----

#[test]
fn saving_replaces_the_file_and_leaves_no_temp_file() {
    let dir = scratch_dir("replace");
    let grid = GridSpec::default();
    let path = dir.join("w.safetensors");
    weight_file::save(&path, &trained_like(&grid, 10), &meta(&grid)).unwrap();
    let newer = trained_like(&grid, 11);
    weight_file::save(&path, &newer, &meta(&grid)).unwrap();
    assert_eq!(dir_entries(&dir), ["w.safetensors"]);
    assert_bit_exact(&weight_file::load(&path).unwrap().0, &newer);
}

#[test]
fn a_failed_save_leaves_the_old_file_intact() {
    let dir = scratch_dir("failed-save");
    let grid = GridSpec::default();
    let path = dir.join("w.safetensors");
    let good = trained_like(&grid, 12);
    weight_file::save(&path, &good, &meta(&grid)).unwrap();
    let before = fs::read(&path).unwrap();

    // Weights that loading would reject are never written.
    let mut broken = trained_like(&grid, 13);
    broken.decoder_weight[[0, 3, 1, 1]] = f32::NAN;
    let err = weight_file::save(&path, &broken, &meta(&grid)).unwrap_err();
    assert!(
        matches!(
            err,
            WeightFileError::Params(ParamsError::NonFinite {
                name: "decoder.weight",
                ..
            })
        ),
        "{err}"
    );
    let other_grid = WeightFileMeta {
        grid: odd_grid(),
        ..meta(&grid)
    };
    assert!(matches!(
        weight_file::save(&path, &good, &other_grid),
        Err(WeightFileError::Params(ParamsError::BeliefGrid { .. }))
    ));
    assert_eq!(fs::read(&path).unwrap(), before);
    assert_eq!(dir_entries(&dir), ["w.safetensors"]);
}

/// The write itself fails after the temp file was written: the target is a
/// non-empty directory, which rename cannot replace. (A read-only directory
/// would not do: the tests may run as root, which ignores permissions.)
#[test]
fn a_failed_write_names_the_path_and_cleans_up() {
    let dir = scratch_dir("failed-write");
    let grid = GridSpec::default();
    let params = trained_like(&grid, 14);
    let target = dir.join("w.safetensors");
    fs::create_dir(&target).unwrap();
    fs::write(target.join("keep"), b"x").unwrap();
    let err = weight_file::save(&target, &params, &meta(&grid)).unwrap_err();
    assert!(
        matches!(&err, WeightFileError::Write { path, .. } if path == &target),
        "{err}"
    );
    assert!(err.to_string().contains("w.safetensors"), "{err}");
    assert_eq!(dir_entries(&dir), ["w.safetensors"]);
    assert_eq!(fs::read(target.join("keep")).unwrap(), b"x");

    let nowhere = dir.join("missing-dir").join("w.safetensors");
    let err = weight_file::save(&nowhere, &params, &meta(&grid)).unwrap_err();
    assert!(
        matches!(&err, WeightFileError::Write { path, .. } if path == &nowhere),
        "{err}"
    );
}

// ---- snapshots ----

/// A heap message full of garbage, as a loaned shared-memory sample may be.
fn uninit_msg() -> Box<MaybeUninit<WeightsMsg>> {
    // SAFETY: any bytes are a valid MaybeUninit.
    unsafe { boxed_filled(0xA5) }
}

/// A valid snapshot of `params` on `grid`.
fn snapshot(params: &Params, grid: &GridSpec, version: u64) -> Box<MaybeUninit<WeightsMsg>> {
    let mut msg = uninit_msg();
    network::snapshot::write_snapshot(&mut msg, params, grid, version, 900 + version, 0.25)
        .unwrap();
    msg
}

fn msg_mut(msg: &mut MaybeUninit<WeightsMsg>) -> &mut WeightsMsg {
    // SAFETY: only called on messages write_snapshot initialised.
    unsafe { msg.assume_init_mut() }
}

/// The documented checksum, computed independently of the library.
fn reference_checksum(msg: &WeightsMsg, cells: usize) -> u32 {
    let mut bytes = Vec::new();
    for v in &msg.parameters[..PARAMETER_COUNT] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    for v in &msg.initial_belief[..16 * cells] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    crc32fast::hash(&bytes)
}

#[test]
fn snapshot_round_trip_is_bit_exact() {
    for grid in [GridSpec::default(), odd_grid()] {
        let params = trained_like(&grid, 20);
        let mut msg = snapshot(&params, &grid, 7);
        let msg = msg_mut(&mut msg);
        assert_eq!(msg.version, 7);
        assert_eq!(msg.iteration, 907);
        assert_eq!(msg.loss, 0.25);
        assert_eq!(msg.geometry, GridGeometry::from(&grid));
        assert_eq!(msg.parameter_count as usize, PARAMETER_COUNT);
        assert_eq!(msg.parameters[..], params.flat_parameters()[..]);
        assert_eq!(msg.checksum, reference_checksum(msg, grid.cells()));
        // The unused tail is zeroed, not left as garbage.
        assert!(
            msg.initial_belief[16 * grid.cells()..]
                .iter()
                .all(|&v| v == 0.0)
        );

        let mut into = Params::zeros(&grid);
        let info = network::snapshot::read_snapshot(msg, &grid, &mut into).unwrap();
        assert_eq!(
            info,
            network::snapshot::SnapshotInfo {
                version: 7,
                iteration: 907,
                loss: 0.25
            }
        );
        assert_bit_exact(&params, &into);
    }
}

#[test]
fn reading_a_snapshot_allocates_only_to_reshape() {
    let grid = GridSpec::default();
    let params = trained_like(&grid, 21);
    let mut msg = snapshot(&params, &grid, 1);
    let msg = msg_mut(&mut msg);
    let mut into = Params::zeros(&grid);
    let (allocs, result) =
        allocations_during(|| network::snapshot::read_snapshot(msg, &grid, &mut into));
    result.unwrap();
    assert_eq!(allocs, 0);
    // Parameters of another grid are reshaped to the snapshot's.
    let mut wrong_shape = Params::zeros(&odd_grid());
    network::snapshot::read_snapshot(msg, &grid, &mut wrong_shape).unwrap();
    assert_bit_exact(&params, &wrong_shape);
    // Writing a snapshot allocates nothing either.
    let mut out = uninit_msg();
    let (allocs, result) = allocations_during(|| {
        network::snapshot::write_snapshot(&mut out, &params, &grid, 2, 0, 0.0).map(|_| ())
    });
    result.unwrap();
    assert_eq!(allocs, 0);
}

#[test]
fn bad_snapshots_are_rejected_and_leave_the_weights_alone() {
    let grid = GridSpec::default();
    let in_use = trained_like(&grid, 30);
    let incoming = trained_like(&grid, 31);
    let check = |msg: &WeightsMsg, expected: &GridSpec| -> SnapshotError {
        let mut into = in_use.clone();
        let err = network::snapshot::read_snapshot(msg, expected, &mut into).unwrap_err();
        assert_bit_exact(&into, &in_use);
        assert!(
            err.to_string().starts_with(&format!(
                "Unable to accept weights snapshot v{} since",
                msg.version
            )),
            "{err}"
        );
        err
    };

    let mut buf = snapshot(&incoming, &grid, 5);
    let msg = msg_mut(&mut buf);
    msg.parameter_count -= 1;
    assert_eq!(
        check(msg, &grid),
        SnapshotError::ParameterCount {
            version: 5,
            found: PARAMETER_COUNT as u32 - 1
        }
    );

    let mut buf = snapshot(&incoming, &grid, 6);
    let msg = msg_mut(&mut buf);
    msg.geometry.width = 0;
    assert!(matches!(
        check(msg, &grid),
        SnapshotError::Geometry { version: 6, .. }
    ));

    // A valid geometry, but not the filter's.
    let shifted = GridSpec {
        robot_col: 24,
        ..grid
    };
    let mut buf = snapshot(&incoming, &shifted, 7);
    assert_eq!(
        check(msg_mut(&mut buf), &grid),
        SnapshotError::WrongGrid {
            version: 7,
            found: shifted,
            expected: grid
        }
    );

    // One flipped bit anywhere in the checked range.
    for flip_belief in [false, true] {
        let mut buf = snapshot(&incoming, &grid, 8);
        let msg = msg_mut(&mut buf);
        let stored = msg.checksum;
        if flip_belief {
            let v = &mut msg.initial_belief[16 * 2500 - 1];
            *v = f32::from_bits(v.to_bits() ^ 1);
        } else {
            let v = &mut msg.parameters[5000];
            *v = f32::from_bits(v.to_bits() ^ (1 << 30));
        }
        let err = check(msg, &grid);
        assert!(
            matches!(err, SnapshotError::Checksum { version: 8, stored: s, computed } if s == stored && computed != stored),
            "{err}"
        );
    }

    // NaN with a matching checksum: caught by the value check, named.
    for (flat, name, index) in [
        (8 * 2 * 49 + 8 + 5, "tracker.weight", 5),
        (PARAMETER_COUNT - 1, "decoder.bias", 0),
    ] {
        let mut buf = snapshot(&incoming, &grid, 9);
        let msg = msg_mut(&mut buf);
        msg.parameters[flat] = f32::NAN;
        msg.checksum = reference_checksum(msg, grid.cells());
        let err = check(msg, &grid);
        assert!(
            matches!(err, SnapshotError::NonFinite { version: 9, name: n, index: i, .. } if n == name && i == index),
            "{err}"
        );
    }
    let mut buf = snapshot(&incoming, &grid, 10);
    let msg = msg_mut(&mut buf);
    msg.initial_belief[123] = f32::INFINITY;
    msg.checksum = reference_checksum(msg, grid.cells());
    assert!(matches!(
        check(msg, &grid),
        SnapshotError::NonFinite {
            name: "initial_belief",
            index: 123,
            ..
        }
    ));
}

#[test]
fn snapshots_of_unusable_weights_are_not_written() {
    let grid = GridSpec::default();
    let mut params = trained_like(&grid, 40);
    let mut msg = uninit_msg();
    // Belief of another grid.
    assert!(matches!(
        network::snapshot::write_snapshot(&mut msg, &params, &odd_grid(), 1, 0, 0.0),
        Err(ParamsError::BeliefGrid { .. })
    ));
    params.encoder_bias[2] = f32::NAN;
    assert!(matches!(
        network::snapshot::write_snapshot(&mut msg, &params, &grid, 1, 0, 0.0),
        Err(ParamsError::NonFinite {
            name: "encoder.bias",
            index: 2,
            ..
        })
    ));
    let bad_grid = GridSpec {
        resolution: 0.0,
        ..grid
    };
    assert!(matches!(
        network::snapshot::write_snapshot(&mut msg, &trained_like(&grid, 40), &bad_grid, 1, 0, 0.0),
        Err(ParamsError::BadGrid(_))
    ));
}

#[test]
fn the_shipped_default_weights_load_and_fit_the_default_grid() {
    let (params, meta) =
        network::weight_file::load_default().expect("the shipped weights are valid");
    assert_eq!(meta.grid, common::geometry::GridSpec::default());
    assert!(meta.iteration > 0, "the shipped weights are trained");
    assert!(params.all_finite());
}
