//! Hostile safetensors files for the property tests of weight files
//! (`network/tests/hostile_weight_files.rs`) and checkpoints
//! (`trainer_process/tests/hostile_checkpoints.rs`, which includes this
//! file by path): a valid file's layout ([`Template`]) with its header
//! mutated field by field — tensors dropped or added, dtypes, shapes and
//! data offsets replaced, metadata entries dropped, added or given hostile
//! values, the declared header length changed, the bytes cut or flipped —
//! and a global allocator that records the largest single allocation, so a
//! test can check that no header field sizes an allocation beyond the
//! file's own bytes.
#![allow(dead_code)] // each test binary uses its own subset

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use proptest::prelude::*;
use proptest::sample::select;

// ---- the largest allocation ----

/// The system allocator, noting the largest request made on a thread while
/// [`largest_allocation_during`] runs there.
pub struct TrackLargest;

thread_local! {
    /// The largest request so far, `None` while not tracking. Const
    /// initialised and without destructor: usable inside the allocator.
    static LARGEST: Cell<Option<usize>> = const { Cell::new(None) };
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|l| {
        if let Some(largest) = l.get() {
            l.set(Some(largest.max(size)));
        }
    });
}

// SAFETY: every call is forwarded to the system allocator unchanged.
unsafe impl GlobalAlloc for TrackLargest {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: the caller's contract is the system allocator's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: TrackLargest = TrackLargest;

/// The largest single allocation `f` makes on this thread, and its result.
pub fn largest_allocation_during<R>(f: impl FnOnce() -> R) -> (usize, R) {
    LARGEST.with(|l| l.set(Some(0)));
    let result = f();
    let largest = LARGEST.with(|l| l.replace(None)).unwrap_or(0);
    (largest, result)
}

/// The most a loader may allocate at once for a file of `len` bytes: the
/// bytes really there twice over (the read buffer is one, the tensors
/// decoded from them another) plus 64 KiB for the parsed header (the
/// headers made here are a few kilobytes), and never what a declared
/// length, shape or grid asks for.
pub fn allocation_bound(len: usize) -> usize {
    2 * len + (64 << 10)
}

// ---- files ----

/// A tensor entry of a safetensors header, as declared (any values).
#[derive(Debug, Clone)]
pub struct Entry {
    pub name: String,
    pub dtype: String,
    pub shape: Vec<u64>,
    /// `None`: consistent with the entries before it and the declared
    /// shape and dtype (what a correct writer puts).
    pub offsets: Option<(u64, u64)>,
}

/// A whole file as declared: entries, metadata (`None`: no
/// `__metadata__`), how the data bytes are filled, and the mutations of
/// the finished bytes.
#[derive(Debug, Clone)]
pub struct FileSpec {
    pub entries: Vec<Entry>,
    pub metadata: Option<Vec<(String, String)>>,
    pub fill: Fill,
    /// The declared header length, `None`: the true one.
    pub declared_len: Option<u64>,
    /// Bytes kept (a cut file), as a fraction of the whole; `None`: all.
    pub cut: Option<f64>,
    /// Bytes overwritten: (position as a fraction of the length, value).
    pub flips: Vec<(f64, u8)>,
}

/// How the data bytes are filled.
#[derive(Debug, Clone, Copy)]
pub enum Fill {
    /// f32 1.0 everywhere: valid values.
    Ones,
    /// Pseudo-random bytes (NaN and infinite values included).
    Random(u64),
}

/// The most data bytes a file gets: a consistent layout that declares more
/// (a huge shape) gets this many, so the file is shorter than it claims.
const MAX_DATA: u64 = 4 << 20;

/// Bytes per element of a dtype name, 1 for unknown names (which the
/// parser rejects anyway).
fn element_size(dtype: &str) -> u64 {
    match dtype {
        "F64" | "I64" | "U64" => 8,
        "F32" | "I32" | "U32" => 4,
        "F16" | "BF16" | "I16" | "U16" => 2,
        _ => 1,
    }
}

/// `s` as a JSON string literal.
fn json_string(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

impl FileSpec {
    /// The bytes of the file.
    pub fn bytes(&self) -> Vec<u8> {
        let mut fields = Vec::new();
        if let Some(metadata) = &self.metadata {
            let entries: Vec<String> = metadata
                .iter()
                .map(|(k, v)| format!("{}:{}", json_string(k), json_string(v)))
                .collect();
            fields.push(format!("\"__metadata__\":{{{}}}", entries.join(",")));
        }
        let mut end = 0u64;
        for e in &self.entries {
            let (start, stop) = e.offsets.unwrap_or_else(|| {
                let size = e
                    .shape
                    .iter()
                    .try_fold(element_size(&e.dtype), |a, &d| a.checked_mul(d))
                    .unwrap_or(u64::MAX);
                (end, end.saturating_add(size))
            });
            end = stop;
            let shape: Vec<String> = e.shape.iter().map(u64::to_string).collect();
            fields.push(format!(
                "{}:{{\"dtype\":{},\"shape\":[{}],\"data_offsets\":[{start},{stop}]}}",
                json_string(&e.name),
                json_string(&e.dtype),
                shape.join(",")
            ));
        }
        let header = format!("{{{}}}", fields.join(","));
        let declared = self.declared_len.unwrap_or(header.len() as u64);
        let mut bytes = declared.to_le_bytes().to_vec();
        bytes.extend_from_slice(header.as_bytes());
        let data_len = end.min(MAX_DATA) as usize;
        match self.fill {
            Fill::Ones => bytes.extend(
                std::iter::repeat_n(1.0f32.to_le_bytes(), data_len / 4 + 1)
                    .flatten()
                    .take(data_len),
            ),
            Fill::Random(seed) => {
                let mut state = seed;
                bytes.extend((0..data_len).map(|_| {
                    // splitmix64
                    state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
                    let mut z = state;
                    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
                    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
                    (z ^ (z >> 31)) as u8
                }));
            }
        }
        for &(at, value) in &self.flips {
            if !bytes.is_empty() {
                let i = ((at * bytes.len() as f64) as usize).min(bytes.len() - 1);
                bytes[i] = value;
            }
        }
        if let Some(keep) = self.cut {
            bytes.truncate((keep * bytes.len() as f64) as usize);
        }
        bytes
    }
}

/// A valid file's layout: its tensors (all F32) and metadata.
#[derive(Debug, Clone)]
pub struct Template {
    pub tensors: Vec<(String, Vec<usize>)>,
    pub metadata: Vec<(String, String)>,
}

impl Template {
    /// The valid file itself.
    pub fn valid(&self) -> FileSpec {
        FileSpec {
            entries: self
                .tensors
                .iter()
                .map(|(name, shape)| Entry {
                    name: name.clone(),
                    dtype: "F32".into(),
                    shape: shape.iter().map(|&d| d as u64).collect(),
                    offsets: None,
                })
                .collect(),
            metadata: Some(self.metadata.clone()),
            fill: Fill::Ones,
            declared_len: None,
            cut: None,
            flips: Vec::new(),
        }
    }
}

/// Dimensions a hostile header may declare.
fn hostile_dims() -> impl Strategy<Value = Vec<u64>> {
    let dim = prop_oneof![
        3 => 0u64..64,
        1 => select(vec![
            0,
            1,
            16,
            128,
            129,
            1 << 20,
            1 << 32,
            u64::MAX / 4,
            u64::MAX,
        ]),
    ];
    proptest::collection::vec(dim, 0..5)
}

fn hostile_dtype() -> impl Strategy<Value = String> {
    prop_oneof![
        3 => Just("F32".to_string()),
        1 => select(vec!["F16", "BF16", "F64", "I64", "U8", "BOOL", "F8_E4M3", "F4", "Q4", ""])
            .prop_map(String::from),
    ]
}

fn hostile_offsets() -> impl Strategy<Value = Option<(u64, u64)>> {
    prop_oneof![
        6 => Just(None),
        1 => (0u64..100_000, 0u64..100_000).prop_map(Some),
        1 => select(vec![(0, u64::MAX), (u64::MAX, u64::MAX), (u64::MAX - 1, 0), (5, 3)])
            .prop_map(Some),
    ]
}

/// Metadata values a hostile or broken writer may put.
pub fn hostile_value() -> impl Strategy<Value = String> {
    prop_oneof![
        2 => select(vec![
            "0",
            "1",
            "-1",
            "16",
            "15",
            "128",
            "129",
            "100000",
            "4294967296",
            "18446744073709551615",
            "18446744073709551616",
            "1e30",
            "-1e30",
            "NaN",
            "inf",
            "-0",
            "0.5",
            "1e-45",
            "",
            " 16",
            "x",
            "deeptrack-weights/1",
            "deeptrack-checkpoint/1",
            "visible,occupied",
            "official",
            "behind",
            "first_moment,second_moment",
            "sum_of_squares",
            ",,,",
            "a,b,c",
        ])
        .prop_map(String::from),
        1 => "\\PC{0,16}",
    ]
}

/// One tensor of the template (`None`: dropped), mostly intact so that
/// many files get past the parser to the loader's own checks: about one in
/// five has its dtype, shape, offsets (or all three) replaced, or is dropped.
fn mutated_entry(name: String, shape: Vec<usize>) -> impl Strategy<Value = Option<Entry>> {
    let shape: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    (0u8..25, hostile_dtype(), hostile_dims(), hostile_offsets()).prop_map(
        move |(roll, dtype, dims, offsets)| {
            let mut entry = Entry {
                name: name.clone(),
                dtype: "F32".into(),
                shape: shape.clone(),
                offsets: None,
            };
            match roll {
                0 => return None,
                1 => entry.dtype = dtype,
                2 => entry.shape = dims,
                3 => entry.offsets = offsets,
                4 => (entry.dtype, entry.shape, entry.offsets) = (dtype, dims, offsets),
                _ => {}
            }
            Some(entry)
        },
    )
}

/// The template's file with its header mutated: see the module doc.
pub fn hostile_file(template: Template) -> impl Strategy<Value = FileSpec> {
    let names: Vec<String> = template.tensors.iter().map(|(n, _)| n.clone()).collect();
    let keys: Vec<String> = template.metadata.iter().map(|(k, _)| k.clone()).collect();
    let entries: Vec<_> = template
        .tensors
        .iter()
        .map(|(name, shape)| mutated_entry(name.clone(), shape.clone()))
        .collect();
    let extra_entry = (
        prop_oneof![select(names), "\\PC{0,12}"],
        hostile_dtype(),
        prop_oneof![Just(Vec::new()), Just(vec![1]), hostile_dims()],
        hostile_offsets(),
    )
        .prop_map(|(name, dtype, shape, offsets)| Entry {
            name,
            dtype,
            shape,
            offsets,
        });
    let extra_entries = prop_oneof![
        3 => Just(Vec::new()),
        1 => proptest::collection::vec(extra_entry, 1..3),
    ];
    let metadata: Vec<_> = template
        .metadata
        .iter()
        .map(|(k, v)| {
            let (k, v) = (k.clone(), v.clone());
            prop_oneof![
                16 => Just(Some((k.clone(), v))),
                1 => Just(None),
                2 => hostile_value().prop_map(move |h| Some((k.clone(), h))),
            ]
        })
        .collect();
    let extra_metadata = proptest::collection::vec(
        (prop_oneof![select(keys), "\\PC{0,12}"], hostile_value()),
        0..3,
    );
    (
        (entries, extra_entries),
        (metadata, extra_metadata, 0u8..30),
        prop_oneof![4 => Just(Fill::Ones), 1 => any::<u64>().prop_map(Fill::Random)],
        prop_oneof![
            8 => Just(None),
            1 => any::<u64>().prop_map(Some),
            1 => select(vec![0, 1, 2, 100, u64::MAX, (100 << 20) + 1]).prop_map(Some),
        ],
        prop_oneof![8 => Just(None), 1 => (0.0f64..1.0).prop_map(Some)],
        prop_oneof![
            4 => Just(Vec::new()),
            1 => proptest::collection::vec((0.0f64..1.0, any::<u8>()), 1..4),
        ],
    )
        .prop_map(
            |(
                (entries, extra),
                (metadata, extra_metadata, no_metadata),
                fill,
                declared_len,
                cut,
                flips,
            )| {
                let mut entries: Vec<Entry> = entries.into_iter().flatten().collect();
                entries.extend(extra);
                let mut metadata: Vec<(String, String)> = metadata.into_iter().flatten().collect();
                metadata.extend(extra_metadata);
                FileSpec {
                    entries,
                    metadata: (no_metadata != 0).then_some(metadata),
                    fill,
                    declared_len,
                    cut,
                    flips,
                }
            },
        )
}

/// Grids a header may claim in its `grid.*` entries besides its own:
/// the largest (most often: a small file claiming it must not make the
/// loader allocate it), one beyond, absurd ones.
pub fn hostile_grid_entries() -> impl Strategy<Value = Vec<(String, String)>> {
    (
        select(vec![
            "128",
            "128",
            "128",
            "16",
            "1",
            "129",
            "100000",
            "0",
            "-3",
            "18446744073709551615",
        ]),
        select(vec!["128", "128", "128", "16", "1", "129", "100000", "0"]),
        select(vec!["0", "13", "127", "200"]),
        select(vec!["0", "8", "127", "200"]),
        select(vec!["1", "1", "0.5", "0", "-1", "NaN", "inf", "1e-45"]),
    )
        .prop_map(|(w, h, row, col, res)| {
            [
                ("grid.width", w),
                ("grid.height", h),
                ("grid.robot_row", row),
                ("grid.robot_col", col),
                ("grid.resolution", res),
            ]
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .to_vec()
        })
}

/// `spec` with its `grid.*` metadata replaced by `grid` (claims a grid its
/// tensors were not made for).
pub fn with_grid(mut spec: FileSpec, grid: Vec<(String, String)>) -> FileSpec {
    if let Some(metadata) = &mut spec.metadata {
        metadata.retain(|(k, _)| !k.starts_with("grid."));
        metadata.extend(grid);
    }
    spec
}
