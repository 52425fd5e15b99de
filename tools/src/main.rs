//! `kestrel`: the command line of Kestrel. Everything it does lives in the `kestrel` library
//! (`tools/src/lib.rs`) and the crates below it; this file only starts it.

fn main() -> std::process::ExitCode {
    kestrel::cli::main()
}
