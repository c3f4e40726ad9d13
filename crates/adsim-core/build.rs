//! Build script: compiles generated tables into the crate (see src/geomag/coeffs.rs).
fn main() {
    println!("cargo::rerun-if-changed=build.rs");
}
