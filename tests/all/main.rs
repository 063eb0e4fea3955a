//! mbrl's integration tests, one binary (one link of libtorch, polars and rerun instead of one
//! per topic). Each topic is one module, named after what it tests; `cargo test --release
//! --test all TOPIC::` runs one topic, `cargo test --release --test all NAME` one test.
//!
//! Where a new test goes, by the stage it exercises (the data flow of `src/`):
//!
//! | module        | what it tests                                                           |
//! |---------------|-------------------------------------------------------------------------|
//! | `dynamics`    | the Acrobot simulator against the authors' data and gymnasium           |
//! | `systems`     | Pendulum, CartPole, MountainCar against gymnasium; schemas; `systems`   |
//! | `contract`    | every system's environment contract, bridged ones too (env_checker)     |
//! | `gym`         | any gymnasium environment through the bridge (`gym:ENV_ID`), MuJoCo too |
//! | `traces`      | record, import/export CSV, replay, info: MCAP and Parquet for Python    |
//! | `logs`        | users' own MCAP logs: `inspect-mcap`, `import-mcap`, logged systems     |
//! | `models`      | every family: fit, sample, save/load, batching, warm starts            |
//! | `eval`        | cross-validation, the metric table, logged futures, `report static`     |
//! | `health`      | fits' health checks and retries in `train`, `eval`, `loop`              |
//! | `planning`    | planners, the optimum, data-set recipes, the MBRL loop                  |
//! | `bench`       | `bench train`, `bench plan`, `bench loop`: figures beside their peers    |
//! | `sweep`       | sweep files, the local and Slurm backends, `report sweep`               |
//! | `render`      | rerun recordings, read back by the `rerun` CLI                          |
//! | `progress`    | what a run prints on a redirected stderr: a plain line per unit of work |
//! | `bad_input`   | bad files and arguments: one clear line, nothing lost                   |
//! | `signals`     | SIGINT/SIGTERM stops, `--resume`, a closed stdout                       |
//! | `reliability` | SIGKILL at random points, a full disk                                   |
//! | `fuzz_readers`| seeded damage to every reader's files                                   |
//! | `docs`        | the guide's `sh tested` blocks (README, docs/), run as written          |
//! | `regression`  | the numbers recorded before each refactor, bit for bit                  |
//!
//! `common` holds the shared helpers: the binary, the reference data, the Python clients
//! (`tests/python/`). Tests share one process, so anything process-wide must not leak between
//! them: a logged system's name belongs to one spec per process (give a test's own spec its
//! own `name`), and no test changes the environment or the working directory.

mod common;

/// The binary pins libtorch's and MKL's CPU kernels at start-up, before any tensor operation
/// (`mbrl::determinism`); so must this process, whose tests run tensor operations in-process
/// in any order and would otherwise be pinned or not by whichever ran first. A constructor in
/// `.init_array` runs before the test harness starts its threads.
#[used]
#[link_section = ".init_array"]
static PIN_CPU_KERNELS: extern "C" fn() = {
    extern "C" fn pin() {
        mbrl::determinism::pin_cpu_kernels();
    }
    pin
};

mod bad_input;
mod bench;
mod contract;
mod docs;
mod dynamics;
mod eval;
mod fuzz_readers;
mod gym;
mod health;
mod logs;
mod models;
mod planning;
mod progress;
mod regression;
mod reliability;
mod render;
mod signals;
mod sweep;
mod systems;
mod traces;
