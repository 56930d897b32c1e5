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

/// glibc malloc settings for tensor work, as (`mallopt` parameter, value, environment variable).
/// By default glibc maps every block over 128 KiB–32 MiB afresh and unmaps it on free, so each
/// activation of a CNN costs page faults on every step; keeping freed blocks (and not trimming the
/// heap) makes steps reuse warm memory. Measured on `ms3l bench training` (code net, batch 64,
/// 2 threads): ≈ 1.6 s → ≈ 0.85 s per step, for Rust and PyTorch alike.
pub const ALLOCATOR_SETTINGS: [(i32, i32, &str); 2] = [
    (libc::M_MMAP_THRESHOLD, 1 << 30, "MALLOC_MMAP_THRESHOLD_"),
    (libc::M_TRIM_THRESHOLD, 1 << 30, "MALLOC_TRIM_THRESHOLD_"),
];

/// Applies `ALLOCATOR_SETTINGS` to this process (training, inference and the benchmarks call it
/// first). Returns the settings glibc accepted.
pub fn tune_allocator() -> Vec<&'static str> {
    let mut accepted = Vec::new();
    for (param, value, name) in ALLOCATOR_SETTINGS {
        // SAFETY: mallopt only adjusts allocator parameters; it is safe to call at any time.
        if unsafe { libc::mallopt(param, value) } == 1 {
            accepted.push(name);
        }
    }
    accepted
}

/// `dlopen`s `path` now and globally (`RTLD_NOW | RTLD_GLOBAL`) and never closes it; the error is
/// `dlerror`'s text.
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
