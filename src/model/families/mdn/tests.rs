//! What only the fitted nets' own tensors show: PETS members start apart, and a fit on raw
//! values keeps identity standardisers.

use super::*;
use crate::model::test_support;

fn fit_one(name: &str, sets: &[&str], data: &Transitions, seed: u64) -> NeuralModel {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let spec = ModelSpec::parse(name, &sets).unwrap();
    fit_many(
        &spec,
        std::slice::from_ref(data),
        &[seed],
        &TrainOptions::default(),
        &mut |_| {},
    )
    .unwrap()
    .remove(0)
}

#[test]
fn pets_members_are_different_nets() {
    let data = test_support::acrobot_transitions("linear");
    let train = data.select(&data.rows_of_episodes(&[8, 9], false));
    let pets = fit_one("pets", &["epochs=3"], &train, 3);
    let p = &pets.params;
    assert_eq!(p.size()[0], 5, "five members");
    for i in 0..5 {
        for j in i + 1..5 {
            let diff = (p.get(i) - p.get(j)).abs().max().double_value(&[]);
            assert!(diff > 1e-3, "members {i} and {j} are identical");
        }
    }
}

#[test]
fn a_fit_on_raw_values_keeps_identity_standardisers() {
    let data = test_support::acrobot_transitions("linear");
    let train = data.select(&data.rows_of_episodes(&[8, 9], false));
    let raw = fit_one("darmdn:1", &["epochs=2", "standardize=false"], &train, 4);
    // The authors' code's DARMDN (@reference) trains on raw values too.
    let reference = fit_one("darmdn:1@reference", &["epochs=2"], &train, 4);
    for m in [&raw, &reference] {
        assert!(m.features.mean.iter().all(|&v| v == 0.0));
        assert!(m.features.std.iter().all(|&v| v == 1.0));
        assert!(m.targets.mean.iter().all(|&v| v == 0.0));
        assert!(m.targets.std.iter().all(|&v| v == 1.0));
    }
    let standard = fit_one("darmdn:1", &["epochs=2"], &train, 4);
    assert!(standard.features.std.iter().any(|&v| v != 1.0));
}
