//! Where the batched engine trains: the CPU (the default) or a CUDA device through libtorch.
//!
//! The choice is made once per process, from the command line's global `--device`, like
//! libtorch's own thread count: it decides how the numbers are computed, not what a model is,
//! so it is not part of a model's configuration. Only training moves to the device (data,
//! weights, optimiser state): trained weights come back to the CPU, where prediction and
//! planning run on batches of a few hundred rows that a GPU's launch latency would not speed
//! up, and where their host-side random streams keep runs bit for bit reproducible.

use std::sync::OnceLock;

use tch::Device;

/// What the user asked for with `--device`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub(crate) enum DeviceChoice {
    /// The CPU, with the hand-written training kernels (the default).
    #[default]
    Cpu,
    /// The first CUDA device; the CPU, with a message, when libtorch sees none.
    Cuda,
    /// CUDA when libtorch sees a device, else the CPU.
    Auto,
}

impl std::fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            DeviceChoice::Cpu => "cpu",
            DeviceChoice::Cuda => "cuda",
            DeviceChoice::Auto => "auto",
        })
    }
}

/// The device a choice resolves to on this machine, and what to tell the user when it is
/// not the one asked for.
pub(crate) fn resolve(choice: DeviceChoice, cuda_available: bool) -> (Device, Option<String>) {
    match (choice, cuda_available) {
        (DeviceChoice::Cpu, _) => (Device::Cpu, None),
        (DeviceChoice::Cuda | DeviceChoice::Auto, true) => (Device::Cuda(0), None),
        (DeviceChoice::Cuda, false) => (
            Device::Cpu,
            Some(
                "--device cuda: libtorch sees no CUDA device on this machine (no GPU, no driver, or a CPU-only libtorch); training on the CPU"
                    .to_string(),
            ),
        ),
        (DeviceChoice::Auto, false) => (Device::Cpu, None),
    }
}

static SELECTED: OnceLock<(DeviceChoice, Device)> = OnceLock::new();

/// Fixes this process's training device from `choice` (first call wins) and returns the
/// message to print when it falls back to the CPU.
pub(crate) fn select(choice: DeviceChoice) -> Option<String> {
    let cuda = choice != DeviceChoice::Cpu && tch::Cuda::is_available();
    let (device, note) = resolve(choice, cuda);
    let _ = SELECTED.set((choice, device));
    note
}

/// The device training runs on in this process (the CPU unless [`select`] chose another).
pub(crate) fn current() -> Device {
    SELECTED.get().map_or(Device::Cpu, |s| s.1)
}

/// What this process was asked for, to pass on to the processes it spawns.
pub(crate) fn requested() -> DeviceChoice {
    SELECTED.get().map_or(DeviceChoice::Cpu, |s| s.0)
}

/// The name a training record keeps of a device (`cpu`, `cuda:0`).
pub(crate) fn name(device: Device) -> String {
    match device {
        Device::Cpu => "cpu".to_string(),
        Device::Cuda(i) => format!("cuda:{i}"),
        other => format!("{other:?}").to_lowercase(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuda_falls_back_to_the_cpu_with_a_message_and_auto_silently() {
        assert_eq!(resolve(DeviceChoice::Cpu, true), (Device::Cpu, None));
        assert_eq!(resolve(DeviceChoice::Auto, true), (Device::Cuda(0), None));
        assert_eq!(resolve(DeviceChoice::Cuda, true), (Device::Cuda(0), None));
        assert_eq!(resolve(DeviceChoice::Auto, false), (Device::Cpu, None));
        let (device, note) = resolve(DeviceChoice::Cuda, false);
        assert_eq!(device, Device::Cpu);
        assert!(note.unwrap().contains("training on the CPU"));
    }
}
