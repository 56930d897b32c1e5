//! Embeds the libtorch library folder as RUNPATH so `ms3l` runs without LD_LIBRARY_PATH.
fn main() {
    // torch-sys (links = "tch") exports the folder it linked against.
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
        println!("cargo:rustc-env=MS3L_LIBTORCH_DIR={dir}");
    }
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
}
