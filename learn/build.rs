//! Embeds the libtorch library folder as RUNPATH, so the binaries and tests of every crate that
//! links libtorch run without LD_LIBRARY_PATH. The crates that link it name this script as their
//! `build`; it has no effect on crates that do not depend on `torch-sys`.
fn main() {
    // torch-sys (links = "tch") exports the folder it linked against to its direct dependents.
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
        println!("cargo:rustc-env=MS3L_LIBTORCH_DIR={dir}");
    }
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
}
