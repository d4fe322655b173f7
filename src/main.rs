//! The `lbdem` binary: parse the command line and hand over to [`lbdem::cli::main`].
fn main() {
    std::process::exit(lbdem::cli::main());
}
