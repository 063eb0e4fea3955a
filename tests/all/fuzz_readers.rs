//! Seeded fuzzing of every reader of files mbrl or its users write: real files, damaged by
//! truncation, byte flips, swapped fields and extreme numbers, must give an error or a
//! value, never a panic or a hang. `MBRL_FUZZ_CASES` sets the cases per reader.

use crate::common;

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use common::{ok, s, tmp};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One damaged copy of `original`.
const LOG_SPEC: &str = common::PENDULUM_LOG_SPEC;

fn mutate(original: &[u8], text: bool, rng: &mut ChaCha8Rng) -> (String, Vec<u8>) {
    let mut b = original.to_vec();
    let n = b.len().max(1);
    let kind = rng.random_range(0..if text { 6 } else { 4 });
    let what = match kind {
        0 => {
            let at = rng.random_range(0..n);
            b.truncate(at);
            format!("truncated at {at}")
        }
        1 => {
            let flips = rng.random_range(1..=4);
            for _ in 0..flips {
                let at = rng.random_range(0..n).min(b.len().saturating_sub(1));
                if let Some(byte) = b.get_mut(at) {
                    *byte ^= rng.random_range(1..=255u8);
                }
            }
            format!("{flips} byte(s) flipped")
        }
        2 => {
            // Two ranges of the same length trade places (fields swapped).
            let len = rng.random_range(1..=(n / 4).max(1));
            let a = rng.random_range(0..n.saturating_sub(len).max(1));
            let c = rng.random_range(0..n.saturating_sub(len).max(1));
            if a + len <= b.len() && c + len <= b.len() && (a + len <= c || c + len <= a) {
                for i in 0..len {
                    b.swap(a + i, c + i);
                }
            }
            format!("{len} bytes at {a} and {c} swapped")
        }
        3 => {
            // A length or count field set to a huge value: the 8 bytes at a random place.
            let at = rng.random_range(0..n).min(b.len().saturating_sub(8));
            if b.len() >= 8 {
                b[at..at + 8].copy_from_slice(&u64::MAX.to_le_bytes()[..]);
            }
            format!("8 bytes at {at} set to 0xff")
        }
        4 => {
            // Two lines trade places (a header and a row, two rows).
            let text = String::from_utf8_lossy(&b).into_owned();
            let mut lines: Vec<&str> = text.split('\n').collect();
            let (i, j) = (
                rng.random_range(0..lines.len()),
                rng.random_range(0..lines.len()),
            );
            lines.swap(i, j);
            b = lines.join("\n").into_bytes();
            format!("lines {i} and {j} swapped")
        }
        _ => {
            // A number becomes an extreme or a non-number.
            let extremes = [
                "1e999",
                "-1e308",
                "NaN",
                "inf",
                "-0",
                "99999999999999999999",
                "",
                "x",
            ];
            let text = String::from_utf8_lossy(&b).into_owned();
            let digits: Vec<usize> = text
                .char_indices()
                .filter(|(_, c)| c.is_ascii_digit())
                .map(|(i, _)| i)
                .collect();
            if digits.is_empty() {
                return ("no number to replace".into(), b);
            }
            let at = digits[rng.random_range(0..digits.len())];
            let end = text[at..]
                .find(|c: char| !(c.is_ascii_digit() || c == '.' || c == 'e' || c == '-'))
                .map_or(text.len(), |e| at + e);
            let with = extremes[rng.random_range(0..extremes.len())];
            b = format!("{}{with}{}", &text[..at], &text[end..]).into_bytes();
            format!("number at {at} replaced by {with:?}")
        }
    };
    (what, b)
}

/// A reader under test: given the damaged file's path, reads it (the result is ignored:
/// an error and a value are both fine).
type Reader = Box<dyn Fn(&Path) + Send>;

/// Runs `cases` damaged copies of `original` through `read` on a worker thread; every case
/// must return within the time limit without panicking. Returns how many cases ran.
fn fuzz(name: &str, original: &Path, text: bool, cases: usize, seed: u64, read: Reader) -> usize {
    let bytes = std::fs::read(original).unwrap();
    let dir = tmp();
    let file_name = original.file_name().unwrap().to_owned();
    let (tx, rx) = mpsc::channel::<(usize, String, bool)>();
    let work_dir = dir.path().to_path_buf();
    // Sidecars of a model are read with their weights: copy the neighbours once.
    for e in std::fs::read_dir(original.parent().unwrap())
        .unwrap()
        .flatten()
    {
        if e.path() != original && e.path().is_file() {
            std::fs::copy(e.path(), work_dir.join(e.file_name())).unwrap();
        }
    }
    let worker = std::thread::spawn(move || {
        // The default hook would print every caught panic; the summary below names them.
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for case in 0..cases {
            let (what, damaged) = mutate(&bytes, text, &mut rng);
            let path: PathBuf = work_dir.join(&file_name);
            std::fs::write(&path, &damaged).unwrap();
            let panicked =
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read(&path))).is_err();
            if tx.send((case, what, panicked)).is_err() {
                return;
            }
        }
    });
    let mut panics = vec![];
    for expected in 0..cases {
        match rx.recv_timeout(Duration::from_secs(30)) {
            Ok((case, what, panicked)) => {
                assert_eq!(case, expected);
                if panicked {
                    panics.push(format!("case {case}: {what}"));
                }
            }
            Err(_) => {
                // Keep the damaged file that hangs, to reproduce it.
                let kept = std::env::temp_dir().join(format!("mbrl-fuzz-hang-{seed:x}-{expected}"));
                let _ = std::fs::copy(dir.path().join(original.file_name().unwrap()), &kept);
                panic!(
                    "{name}: case {expected} hangs (no answer in 30 s); the file is kept at {}",
                    kept.display()
                )
            }
        }
    }
    worker.join().unwrap();
    assert!(panics.is_empty(), "{name}: readers panicked on {panics:#?}");
    cases
}

#[test]
fn damaged_files_give_errors_never_panics_or_hangs() {
    let cases = common::env_count("MBRL_FUZZ_CASES", 800);
    let dir = tmp();
    let d = dir.path();
    ok(&[
        "record",
        "--system",
        "acrobot",
        "--episodes",
        "3",
        "--steps",
        "40",
        "--out",
        s(&d.join("trace/t")),
    ]);
    let mcap = d.join("trace/t.mcap");
    let parquet = d.join("trace/t.parquet");
    ok(&["export", s(&mcap), "--csv", s(&d.join("csv/t.csv"))]);
    ok(&[
        "train",
        "--trace",
        s(&mcap),
        "--model",
        "darmdn_det:1",
        "--set",
        "epochs=3",
        "--fit-attempts",
        "1",
        "--keep-unhealthy",
        "--out",
        s(&d.join("model/m")),
    ]);
    ok(&[
        "eval",
        "--train",
        s(&mcap),
        "--models",
        "arlin",
        "--folds",
        "3",
        "--starts",
        "3",
        "--futures",
        "2",
        "--horizon",
        "3",
        "--out",
        s(&d.join("eval")),
    ]);
    ok(&[
        "loop",
        "--system",
        "acrobot",
        "--model",
        "arlin",
        "--planner",
        "rs:5",
        "--epochs",
        "2",
        "--steps",
        "20",
        "--seeds",
        "0",
        "--out",
        s(&d.join("run")),
    ]);
    // Each damaged file lives alone in its own folder, so a trace's pair check does not
    // mask the reader's own checks.
    let alone = |from: &Path, name: &str| {
        let to = d.join(format!("alone_{name}"));
        std::fs::create_dir_all(&to).unwrap();
        let target = to.join(from.file_name().unwrap());
        std::fs::copy(from, &target).unwrap();
        target
    };
    let spec_file = d.join("spec/spec.json");
    std::fs::create_dir_all(spec_file.parent().unwrap()).unwrap();
    let spec = mbrl::system::by_name("acrobot").unwrap().spec().to_json();
    std::fs::write(&spec_file, &spec).unwrap();
    let names_file = d.join("names/models.txt");
    std::fs::create_dir_all(names_file.parent().unwrap()).unwrap();
    std::fs::write(&names_file, "darmdn:10\nepochs=300\nlr=1e-3\nwidth=50\n").unwrap();

    // Users' logs: a ROS 2 and a protobuf one written by the real Python clients, and a spec.
    let logs = d.join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    for encoding in ["ros2", "protobuf"] {
        let log = logs.join(format!("{encoding}.mcap"));
        common::python(
            "write_pendulum_log.py",
            &[
                encoding,
                common::s(&log),
                common::s(&logs.join(format!("{encoding}.json"))),
            ],
        );
    }
    let log_spec_file = d.join("log_spec/spec.toml");
    std::fs::create_dir_all(log_spec_file.parent().unwrap()).unwrap();
    std::fs::write(&log_spec_file, LOG_SPEC).unwrap();
    let log_spec = mbrl::trace::logs::spec::Checked::parse(LOG_SPEC).unwrap();
    let log_spec = std::sync::Arc::new(log_spec);

    use mbrl::trace::{self, ReadMode};
    let import_and_inspect = |spec: std::sync::Arc<mbrl::trace::logs::spec::Checked>| -> Reader {
        Box::new(move |p| {
            let _ = mbrl::trace::logs::import(p, &spec);
            let _ = mbrl::trace::logs::inspect(p, None);
        })
    };
    let readers: Vec<(&str, PathBuf, bool, Reader)> = vec![
        (
            "ROS 2 log (import-mcap, inspect-mcap)",
            alone(&logs.join("ros2.mcap"), "ros2"),
            false,
            import_and_inspect(log_spec.clone()),
        ),
        (
            "protobuf log (import-mcap, inspect-mcap)",
            alone(&logs.join("protobuf.mcap"), "protobuf"),
            false,
            import_and_inspect(log_spec.clone()),
        ),
        (
            "log spec TOML",
            log_spec_file.clone(),
            true,
            Box::new(|p| {
                let _ = mbrl::trace::logs::spec::Checked::read(p);
            }),
        ),
        (
            "trace MCAP (strict and --recover)",
            alone(&mcap, "mcap"),
            false,
            Box::new(|p| {
                let _ = trace::read_trace(p, ReadMode::Strict);
                let _ = trace::read_trace(p, ReadMode::Recover);
            }),
        ),
        (
            "trace Parquet",
            alone(&parquet, "parquet"),
            false,
            Box::new(|p| {
                let _ = trace::read_trace(p, ReadMode::Strict);
            }),
        ),
        (
            "CSV import",
            d.join("csv/t.csv"),
            true,
            Box::new(|p| {
                let _ =
                    trace::csv_io::import(p, mbrl::system_by_name("acrobot").unwrap(), "imported");
            }),
        ),
        (
            "model weights (safetensors)",
            d.join("model/m.safetensors"),
            false,
            Box::new(|p| {
                let _ = mbrl::model::load(&p.with_extension(""));
            }),
        ),
        (
            "model sidecar (JSON)",
            d.join("model/m.json"),
            true,
            Box::new(|p| {
                let _ = mbrl::model::load(&p.with_extension(""));
            }),
        ),
        (
            "futures MCAP",
            d.join("eval/futures.mcap"),
            false,
            Box::new(|p| {
                let _ = trace::futures_io::read(p);
            }),
        ),
        (
            "metrics table (Parquet, through polars)",
            d.join("eval/metrics.parquet"),
            false,
            Box::new(|p| {
                let _ = mbrl::report::aggregate(&[p.parent().unwrap().to_path_buf()], "valid");
            }),
        ),
        (
            "calibration table (Parquet)",
            d.join("eval/calibration.parquet"),
            false,
            Box::new(|p| {
                let _ = mbrl::metrics::read_calibration(p);
            }),
        ),
        (
            "loop statistics (Parquet)",
            d.join("run/seed_0/epochs.parquet"),
            false,
            Box::new(|p| {
                let _ = mbrl::mbrl_loop::read_epoch_rows(p);
            }),
        ),
        (
            "loop configuration (run.json)",
            d.join("run/run.json"),
            true,
            Box::new(|p| {
                let _ = mbrl::mbrl_loop::read_config(p.parent().unwrap());
            }),
        ),
        (
            "system specification (JSON)",
            spec_file.clone(),
            true,
            Box::new(|p| {
                let text = String::from_utf8_lossy(&std::fs::read(p).unwrap()).into_owned();
                let _ = mbrl::system::SystemSpec::from_json(&text);
            }),
        ),
        (
            "model names and --set values",
            names_file.clone(),
            true,
            Box::new(|p| {
                let text = String::from_utf8_lossy(&std::fs::read(p).unwrap()).into_owned();
                let mut lines = text.lines();
                let name = lines.next().unwrap_or("");
                let sets: Vec<String> = lines.map(str::to_string).collect();
                let _ = mbrl::model::ModelSpec::parse(name, &sets);
            }),
        ),
    ];
    // Caught panics are counted below; a guarded decoder's is mbrl's own error path, so only
    // unguarded ones are printed (they are the failures).
    let default_hook = std::panic::take_hook();
    let test_thread = std::thread::current().id();
    std::panic::set_hook(Box::new(move |info| {
        if !mbrl::guard::active() || std::thread::current().id() == test_thread {
            default_hook(info);
        }
    }));
    let mut total = 0;
    let mut lines = vec![];
    for (k, (name, file, text, read)) in readers.into_iter().enumerate() {
        let n = fuzz(name, &file, text, cases, 0xf022 + k as u64, read);
        lines.push(format!("{name}: {n} damaged files"));
        total += n;
    }
    println!(
        "fuzzed {total} damaged files, no panic, no hang:\n{}",
        lines.join("\n")
    );
}
