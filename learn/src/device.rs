//! Picking the compute device. The PyPI libtorch keeps CUDA in `libtorch_cuda.so`, which the linker
//! drops as unused (`--as-needed`), so CUDA is invisible until that library is mapped by hand.

use std::ffi::CString;
use std::path::Path;

use tch::Device;

/// Where training and inference run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceChoice {
    /// CUDA device 0 when one is visible, else the CPU.
    #[default]
    Auto,
    /// The CPU, even when CUDA is available.
    Cpu,
    /// CUDA device 0; an error when this libtorch has no CUDA or no device is visible.
    Cuda,
}

impl std::str::FromStr for DeviceChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda),
            _ => Err(format!("unknown device {s:?} (auto, cpu, cuda)")),
        }
    }
}

/// The folder of the libtorch this binary was linked against (set by `build.rs`).
pub fn libtorch_dir() -> Option<&'static str> {
    option_env!("MS3L_LIBTORCH_DIR")
}

/// Maps `libtorch_cuda.so` when this libtorch has one. `Ok(false)`: a CPU-only libtorch.
pub fn load_cuda() -> Result<bool, String> {
    let Some(dir) = libtorch_dir() else { return Ok(false) };
    let path = Path::new(dir).join("libtorch_cuda.so");
    if !path.exists() {
        return Ok(false);
    }
    load_library(&path)?;
    Ok(true)
}

/// Resolves `choice` to a device; `Cuda` without a visible device is an error.
pub fn pick(choice: DeviceChoice) -> Result<Device, String> {
    match choice {
        DeviceChoice::Cpu => Ok(Device::Cpu),
        DeviceChoice::Auto => Ok(if load_cuda().unwrap_or(false) && tch::Cuda::is_available() {
            Device::Cuda(0)
        } else {
            Device::Cpu
        }),
        DeviceChoice::Cuda => {
            if !load_cuda()? {
                return Err("this libtorch has no CUDA support (libtorch_cuda.so missing)".into());
            }
            if !tch::Cuda::is_available() {
                return Err("no CUDA device is visible".into());
            }
            Ok(Device::Cuda(0))
        }
    }
}

/// One glibc malloc setting, as `mallopt` takes it and as the environment variable spells it (for
/// a process we start, such as the PyTorch side of the benchmark).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MallocSetting {
    /// The `mallopt` parameter.
    pub param: i32,
    /// Its value for `mallopt`.
    pub value: i32,
    /// The glibc environment variable with the same effect.
    pub env: &'static str,
    /// Its value in the environment.
    pub env_value: &'static str,
}

/// glibc malloc settings for tensor work. By default glibc maps every block over 128 KiB–32 MiB
/// afresh and unmaps it on free, so each activation of a CNN costs page faults on every step;
/// serving blocks up to 1 GiB from the heap and never trimming it makes steps reuse warm memory.
/// Trimming must be off, not merely high: the paper net's batch-64 forward frees 1.0–1.3 GB at
/// once (five 134–268 MB activations), so with a 1 GiB trim threshold glibc returned the heap top
/// to the kernel after every forward and faulted ≈ 1.1 GB back in on the next (280 k minor faults
/// per forward; that alone made Rust 1.2× PyTorch, whose interleaved small Python objects happened
/// to pin the heap top). Measured on `ms3l bench training` (code net, batch 64, 2 threads): ≈ 1.6 s
/// → ≈ 0.85 s per step, for Rust and PyTorch alike.
pub const ALLOCATOR_SETTINGS: [MallocSetting; 2] = [
    MallocSetting {
        param: libc::M_MMAP_THRESHOLD,
        value: 1 << 30,
        env: "MALLOC_MMAP_THRESHOLD_",
        env_value: "1073741824",
    },
    // -1: never trim (glibc takes the value as size_t, so -1 is SIZE_MAX; the variable likewise).
    MallocSetting {
        param: libc::M_TRIM_THRESHOLD,
        value: -1,
        env: "MALLOC_TRIM_THRESHOLD_",
        env_value: "18446744073709551615",
    },
];

/// Applies `ALLOCATOR_SETTINGS` to this process (training, inference and the benchmarks call it
/// first). Returns the settings glibc accepted.
pub fn tune_allocator() -> Vec<&'static str> {
    let mut accepted = Vec::new();
    for s in ALLOCATOR_SETTINGS {
        // SAFETY: mallopt only adjusts allocator parameters; it is safe to call at any time.
        if unsafe { libc::mallopt(s.param, s.value) } == 1 {
            accepted.push(s.env);
        }
    }
    accepted
}

/// Loads a shared library globally (`RTLD_NOW | RTLD_GLOBAL`) and keeps it for the process's life.
pub fn load_library(path: &Path) -> Result<(), String> {
    let c = CString::new(path.as_os_str().as_encoded_bytes()).map_err(|e| e.to_string())?;
    // SAFETY: dlopen with a valid NUL-terminated path; the handle is kept for the process's life.
    let handle = unsafe { libc::dlopen(c.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
    if handle.is_null() {
        // SAFETY: dlerror returns a NUL-terminated string or NULL.
        let msg = unsafe { libc::dlerror() };
        if msg.is_null() {
            return Err(format!("{}: unknown dlopen error", path.display()));
        }
        // SAFETY: non-null, NUL-terminated, valid until the next dl* call.
        let text = unsafe { std::ffi::CStr::from_ptr(msg) }.to_string_lossy().into_owned();
        return Err(text);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn glibc_accepts_the_allocator_settings() {
        assert_eq!(tune_allocator(), vec!["MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_"]);
    }

    #[test]
    fn cpu_is_always_there_and_auto_resolves() {
        assert_eq!(pick(DeviceChoice::Cpu).unwrap(), Device::Cpu);
        let auto = pick(DeviceChoice::Auto).unwrap();
        assert_eq!(auto == Device::Cpu, !tch::Cuda::is_available());
        assert!("gpu".parse::<DeviceChoice>().is_err());
    }
}
