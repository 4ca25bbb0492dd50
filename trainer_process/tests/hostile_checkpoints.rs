//! Hostile checkpoints: arbitrary and mutated headers (declared lengths,
//! shapes, dtypes, offsets, optimiser slots, metadata entries and grids)
//! give an error naming the file, never a panic, and no allocation beyond a
//! small multiple of the file's real size.

#[path = "../../network/tests/hostile_files/mod.rs"]
mod hostile_files;

use hostile_files::{
    Template, allocation_bound, hostile_file, hostile_grid_entries, largest_allocation_during,
    with_grid,
};
use network::metadata;
use network::model::TENSOR_NAMES;
use proptest::prelude::*;
use test_support::{ScratchDir, tiny_grid};
use trainer_process::checkpoint::{self, FORMAT_VERSION, LoadError};

const SLOTS: [&str; 2] = ["first_moment", "second_moment"];

/// The layout of a valid Adam checkpoint on [`tiny_grid`].
fn template() -> Template {
    let g = tiny_grid();
    let mut tensors = Vec::new();
    for prefix in std::iter::once("params".to_string()).chain(SLOTS.map(|s| format!("optim.{s}"))) {
        for (name, shape) in TENSOR_NAMES.iter().zip(network::model::model_shapes(&g)) {
            tensors.push((format!("{prefix}.{name}"), shape));
        }
    }
    let mut metadata: Vec<(String, String)> = [
        ("format", FORMAT_VERSION),
        ("iteration", "12"),
        ("snapshot_version", "3"),
        ("running_loss", "0.5"),
        ("optimiser.steps", "12"),
        ("optimiser.slots", "first_moment,second_moment"),
        ("recipe.lr", "0.01"),
        ("recipe.optimizer", "adam"),
        ("note", "hostile_checkpoints"),
    ]
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .to_vec();
    metadata.extend(
        metadata::grid_entries(&g)
            .into_iter()
            .map(|(k, v)| (k.to_string(), v)),
    );
    Template { tensors, metadata }
}

#[test]
fn the_template_is_a_valid_checkpoint() {
    let dir = ScratchDir::new("hostile_checkpoint");
    let file = dir.join("template.safetensors");
    std::fs::write(&file, template().valid().bytes()).unwrap();
    let c = checkpoint::load(&file).unwrap();
    assert_eq!(c.grid, tiny_grid());
    assert_eq!(c.state.iteration, 12);
    let slots: Vec<&str> = c.slots.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(slots, SLOTS);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn mutated_headers_are_refused_with_the_path_without_panic_or_outsized_allocation(
        spec in hostile_file(template()),
        grid_claim in proptest::option::weighted(0.3, hostile_grid_entries()),
    ) {
        let spec = match grid_claim {
            Some(entries) => with_grid(spec, entries),
            None => spec,
        };
        let bytes = spec.bytes();
        let dir = ScratchDir::new("hostile_checkpoint");
        let file = dir.join("mutated.safetensors");
        std::fs::write(&file, &bytes).unwrap();
        let (largest, result) = largest_allocation_during(|| checkpoint::load(&file));
        prop_assert!(
            largest <= allocation_bound(bytes.len()),
            "allocated {} bytes at once for a {}-byte file",
            largest,
            bytes.len()
        );
        match result {
            Ok(c) => prop_assert!(c.grid.validate().is_ok()),
            Err(e) => {
                prop_assert!(!matches!(e, LoadError::Read { .. }), "{}", e);
                let text = e.to_string();
                let named = format!("Unable to load the checkpoint {}", file.display());
                prop_assert!(text.starts_with(&named), "{}", text);
            }
        }
    }
}
