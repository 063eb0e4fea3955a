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

/// The authors' DMDN has batch norm in its residual block: the mean that rollouts and
/// planners use (the folded fast path) must be the mixture mean that the density scores
/// (running statistics applied as written, `Pass::Eval`).
#[test]
fn a_batch_norm_net_predicts_the_mean_its_density_scores() {
    let data = test_support::acrobot_transitions("linear");
    let train = data.select(&data.rows_of_episodes(&[7, 8, 9], true));
    let model = fit_one("dmdn:3@reference", &["epochs=3"], &train, 5);
    let rows = data.select(&data.rows_of_episodes(&[0], true));
    let (n, d) = (rows.len(), model.observation_dim);
    let folded = model
        .next_std(&rows.observations, &rows.actions, None)
        .unwrap();
    let x = model
        .feature_tensor(&rows.observations, &rows.actions)
        .unwrap();
    let y = to_tensor(&model.targets.apply(&rows.next), d);
    let (heads, _) = tch::no_grad(|| model.teacher_forced_heads(&x, &y));
    let (log_w, mu, _) = model.joint_mixture(heads);
    let mean = (log_w.softmax(-1, Kind::Float).unsqueeze(-1) * mu).sum_dim_intlist(
        1i64,
        false,
        Kind::Float,
    );
    let eval = f32s(&mean).unwrap();
    assert_eq!(eval.len(), n * d);
    let worst = folded
        .iter()
        .zip(&eval)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    let scale = eval.iter().map(|v| v.abs()).fold(0f32, f32::max);
    assert!(scale > 0.1, "a real prediction ({scale})");
    assert!(
        worst < 1e-4 * scale,
        "folded mean off the density's mean by {worst} (scale {scale})"
    );
}

/// PETS draws each row from one member and evaluates only that member on it; the draws
/// equal the all-members path's bit for bit, at every batch size the planners and the vector
/// environments use, and a second seed gives other draws. At one libtorch thread, the CLI's
/// and the package's default: with more, a product's split between threads depends on its
/// shape (and on the machine's load), and so do its last bits.
#[test]
fn pets_member_per_row_draws_equal_the_all_members_draws() {
    use rand::SeedableRng;
    // libtorch's pool size is per thread under OpenMP: this sets this test's alone.
    tch::set_num_threads(1);
    let data = test_support::acrobot_transitions("linear");
    let train = data.select(&data.rows_of_episodes(&[8, 9], true));
    let pets = fit_one("pets", &["epochs=2"], &train, 6);
    for n in (1usize..=12).chain([16, 64, 100, 256, 1000]) {
        let rows: Vec<usize> = (0..n).map(|i| (i * 37) % data.len()).collect();
        let rows = data.select(&rows);
        let x = pets
            .standardized_features(&rows.observations, &rows.actions)
            .unwrap();
        let mut a = ChaCha8Rng::seed_from_u64(n as u64);
        let mut b = a.clone();
        let per_row = pets.sample_member_per_row(&x, &mut a).unwrap();
        let all = pets.joint_next_std(&x, Some(&mut b)).unwrap();
        assert_eq!(per_row.len(), n * pets.observation_dim);
        let same = per_row
            .iter()
            .zip(&all)
            .all(|(p, q)| p.to_bits() == q.to_bits());
        assert!(
            same,
            "n = {n}: the member-per-row draws differ from the all-members draws"
        );
        assert_eq!(
            a.random::<u64>(),
            b.random::<u64>(),
            "n = {n}: the generators moved alike"
        );
        let other = pets
            .sample_member_per_row(&x, &mut ChaCha8Rng::seed_from_u64(n as u64 + 1000))
            .unwrap();
        assert!(other.iter().zip(&per_row).any(|(p, q)| p != q));
    }
}
