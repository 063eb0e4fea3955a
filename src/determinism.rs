//! What makes the same seed give the same numbers on every machine, not only on the one that
//! ran first: libtorch's CPU kernels and MKL's BLAS are pinned to their AVX2 code paths.
//!
//! Why: ATen picks its vectorised kernels (tanh, softmax, reductions) by the CPU's widest
//! instruction set, and MKL its GEMM blocking likewise; an AVX-512 machine and an AVX2 one
//! then train different weights from the same seed (measured: DARMDN(10) after 3 epochs,
//! different weight hashes; a batched fit and the same fits alone differing by 2 % in one
//! epoch under MKL's automatic branch). AVX2 is the widest set that current x86-64 servers
//! all have. A user's own `ATEN_CPU_CAPABILITY` or `MKL_CBWR` is left alone, and a CPU without
//! AVX2 keeps the libraries' own choice (asking for AVX2 there would be an illegal
//! instruction).

/// The instruction sets each value of `ATEN_CPU_CAPABILITY` needs (ATen's own test for its
/// AVX-512 kernels asks for F, VL, BW and DQ with FMA). libtorch trusts the variable: naming
/// a set the CPU lacks stops the process with an illegal instruction at the first tensor
/// operation, with no message.
#[cfg(target_arch = "x86_64")]
fn cpu_has(capability: &str) -> Option<bool> {
    use std::arch::is_x86_feature_detected as has;
    match capability {
        "avx512" => Some(
            has!("avx512f")
                && has!("avx512vl")
                && has!("avx512bw")
                && has!("avx512dq")
                && has!("fma"),
        ),
        "avx2" => Some(has!("avx2") && has!("fma")),
        "default" => Some(true),
        _ => None,
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn cpu_has(capability: &str) -> Option<bool> {
    (capability == "default").then_some(true)
}

/// Refuses a user's `ATEN_CPU_CAPABILITY` that names kernels this CPU cannot run (a faster
/// setting copied from another machine, say), in one line, before libtorch would crash on it.
pub fn check_user_kernels() -> Result<(), String> {
    let Some(value) = std::env::var_os("ATEN_CPU_CAPABILITY") else {
        return Ok(());
    };
    let value = value.to_string_lossy().to_lowercase();
    if cpu_has(&value) == Some(false) {
        return Err(format!(
            "ATEN_CPU_CAPABILITY={value} asks libtorch for {value} kernels, which this CPU does not have (libtorch would stop on an illegal instruction); unset it (mbrl pins avx2 where the CPU has it) or name a set the CPU has"
        ));
    }
    Ok(())
}

/// Sets the pins unless the user set them. Call before the first tensor operation: both
/// libraries read them once.
pub fn pin_cpu_kernels() {
    #[cfg(target_arch = "x86_64")]
    let avx2 =
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma");
    #[cfg(not(target_arch = "x86_64"))]
    let avx2 = false;
    // STRICT: also reproducible whatever the buffers' alignment, run after run.
    let (capability, cbwr) = if avx2 {
        (Some("avx2"), "AVX2,STRICT")
    } else {
        (None, "AUTO,STRICT")
    };
    // Called at start-up (and at the start of in-process tests), before any other thread
    // reads the environment.
    if let Some(c) = capability {
        if std::env::var_os("ATEN_CPU_CAPABILITY").is_none() {
            std::env::set_var("ATEN_CPU_CAPABILITY", c);
        }
    }
    if std::env::var_os("MKL_CBWR").is_none() {
        std::env::set_var("MKL_CBWR", cbwr);
    }
}
