//! Which device the region networks run on: the CPU (always), or a CUDA GPU
//! when fdls is built with the `cuda` feature (`--device cuda[:N]`).
//!
//! Only the networks move: features, refinement and the temporal solve stay
//! on the CPU, where they are cheap next to the products of the networks.

use std::fmt;
use std::str::FromStr;

use anyhow::{bail, Context, Result};
use candle_core::Device;

/// A compute device, as `--device` names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ComputeDevice {
    /// The CPU.
    #[default]
    Cpu,
    /// CUDA GPU number N (`cuda` is `cuda:0`).
    Cuda(usize),
}

/// Fixes candle's CPU thread count for the process, once, at its start
/// (before any other thread runs: it sets `RAYON_NUM_THREADS`).
///
/// Without that variable candle works its count out anew at every matrix
/// product, parsing /proc/cpuinfo each time: 10–15 % of an ICT training
/// (86 s → 68–73 s on 2 cores). Its answer (the physical cores) goes into
/// the variable, and rayon's pool is built first with rayon's own default
/// (every logical CPU), so neither count changes. A value already set wins.
pub fn fix_cpu_thread_count() {
    const VAR: &str = "RAYON_NUM_THREADS";
    if std::env::var_os(VAR).is_some() {
        return;
    }
    let logical = std::thread::available_parallelism().map_or(1, |n| n.get());
    let candle = candle_core::utils::get_num_threads();
    // The caller's promise: no other thread reads the environment meanwhile.
    std::env::set_var(VAR, candle.to_string());
    // Fails only if a pool exists already: then it keeps its size.
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(logical)
        .build_global();
}

/// Whether this build has the CUDA backend (the `cuda` cargo feature).
pub const CUDA_BUILT: bool = cfg!(feature = "cuda");

impl FromStr for ComputeDevice {
    type Err = anyhow::Error;

    fn from_str(s: &str) -> Result<ComputeDevice> {
        match s.trim() {
            "cpu" => Ok(ComputeDevice::Cpu),
            "cuda" => Ok(ComputeDevice::Cuda(0)),
            other => match other.strip_prefix("cuda:") {
                Some(n) => n.parse().map(ComputeDevice::Cuda).map_err(|_| {
                    anyhow::anyhow!(
                        "device {other:?}: the GPU number after cuda: must be 0, 1, ..."
                    )
                }),
                None => bail!("device {other:?}: expected cpu, cuda or cuda:N"),
            },
        }
    }
}

impl fmt::Display for ComputeDevice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ComputeDevice::Cpu => write!(f, "cpu"),
            ComputeDevice::Cuda(n) => write!(f, "cuda:{n}"),
        }
    }
}

impl ComputeDevice {
    /// Opens the device; a GPU this build or this machine lacks is a clear error.
    pub fn open(&self) -> Result<Device> {
        match *self {
            ComputeDevice::Cpu => Ok(Device::Cpu),
            ComputeDevice::Cuda(n) => {
                if !CUDA_BUILT {
                    bail!(
                        "--device {self}: this fdls was built without CUDA; rebuild it with \
                         `cargo build --release --features cuda` (needs the CUDA toolkit), or use --device cpu"
                    );
                }
                Device::new_cuda(n).with_context(|| {
                    format!("--device {self}: no usable CUDA GPU number {n} on this machine (check nvidia-smi and the driver)")
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_parse_and_print_as_the_flag_names_them() {
        for (text, dev) in [
            ("cpu", ComputeDevice::Cpu),
            ("cuda", ComputeDevice::Cuda(0)),
            ("cuda:1", ComputeDevice::Cuda(1)),
        ] {
            assert_eq!(text.parse::<ComputeDevice>().unwrap(), dev);
        }
        assert_eq!(ComputeDevice::Cuda(2).to_string(), "cuda:2");
        let e = "gpu".parse::<ComputeDevice>().unwrap_err().to_string();
        assert!(e.contains("expected cpu, cuda or cuda:N"), "{e}");
        let e = "cuda:x".parse::<ComputeDevice>().unwrap_err().to_string();
        assert!(e.contains("GPU number"), "{e}");
    }

    #[test]
    fn a_gpu_this_build_lacks_is_a_clear_error() {
        assert!(ComputeDevice::Cpu.open().unwrap().is_cpu());
        if !CUDA_BUILT {
            let e = ComputeDevice::Cuda(0).open().unwrap_err().to_string();
            assert!(
                e.contains("built without CUDA") && e.contains("--features cuda"),
                "{e}"
            );
        }
    }
}
