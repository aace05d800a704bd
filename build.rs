//! Links the system OpenBLAS (libopenblas-dev), the BLAS and LAPACK behind clarabel's
//! semidefinite cone (its `blas-src` and `lapack-src` features name no provider).

fn main() {
    println!("cargo:rustc-link-lib=dylib=openblas");
}
