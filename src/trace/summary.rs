//! Human-readable summary of a trace (`mbrl info`).

use std::fmt::Write as _;

use crate::trace::Trace;

pub(crate) struct ObservableStats {
    pub name: String,
    pub min: f64,
    pub max: f64,
    pub mean: f64,
}

pub(crate) fn observable_stats(trace: &Trace, names: &[&str]) -> Vec<ObservableStats> {
    names
        .iter()
        .enumerate()
        .map(|(j, name)| {
            let values = trace
                .episodes
                .iter()
                .flat_map(|e| e.observations.iter().map(move |o| o[j]));
            let (mut min, mut max, mut sum, mut n) =
                (f64::INFINITY, f64::NEG_INFINITY, 0.0, 0usize);
            for v in values {
                min = min.min(v);
                max = max.max(v);
                sum += v;
                n += 1;
            }
            ObservableStats {
                name: name.to_string(),
                min,
                max,
                mean: sum / n.max(1) as f64,
            }
        })
        .collect()
}

pub(crate) fn render(trace: &Trace, names: &[&str]) -> String {
    let mut s = String::new();
    let m = &trace.meta;
    let _ = writeln!(s, "system        {}", m.system.name());
    let _ = writeln!(s, "policy        {}", m.policy);
    let _ = writeln!(
        s,
        "seed          {}",
        m.seed.map(|v| v.to_string()).unwrap_or_else(|| "-".into())
    );
    let _ = writeln!(s, "episode_len   {}", m.episode_length);
    let _ = writeln!(s, "created_at    {}", m.created_at);
    let _ = writeln!(s, "mbrl_version  {}", m.mbrl_version);
    let _ = writeln!(s, "content_hash  {}", trace.content_hash());
    for (k, v) in &m.extra {
        // Multi-line values (an imported log's spec) stay in the value column.
        let v = v.trim_end().replace('\n', "\n              ");
        let _ = writeln!(s, "{:<13} {v}", k);
    }
    let _ = writeln!(
        s,
        "episodes      {}  steps {}  rows {}",
        trace.episodes.len(),
        trace.total_steps(),
        trace.total_rows()
    );
    let _ = writeln!(
        s,
        "\n{:<14} {:>12} {:>12} {:>12}",
        "observable", "min", "max", "mean"
    );
    for st in observable_stats(trace, names) {
        let _ = writeln!(
            s,
            "{:<14} {:>12.6} {:>12.6} {:>12.6}",
            st.name, st.min, st.max, st.mean
        );
    }
    let _ = writeln!(
        s,
        "\n{:>7} {:>6} {:>7} {:>12}  policy / source",
        "episode", "epoch", "steps", "mean_reward"
    );
    for e in &trace.episodes {
        let _ = writeln!(
            s,
            "{:>7} {:>6} {:>7} {:>12.6}  {} / {}",
            e.index,
            e.epoch,
            e.steps(),
            e.mean_reward(),
            e.policy,
            e.source
        );
    }
    let all: f64 = trace.episodes.iter().flat_map(|e| &e.rewards).sum();
    let _ = writeln!(
        s,
        "mean reward over all steps: {:.6}",
        all / trace.total_steps().max(1) as f64
    );
    s
}
