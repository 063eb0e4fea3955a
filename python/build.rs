//! Lets the extension find libtorch where pip put it: `site-packages/torch/lib`, beside the
//! package's own folder. The path is relative to the extension (`$ORIGIN`), so the installed
//! package moves with its venv; nothing of the build machine is baked in. `microbrl` imports
//! torch first, so at run time the libraries are already loaded and this path only names them.

fn main() {
    println!("cargo:rustc-link-arg=-Wl,-rpath,$ORIGIN/../torch/lib");
}
