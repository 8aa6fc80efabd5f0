//! `kilc-tune`: the command-line front end of the kilc library.
fn main() -> std::process::ExitCode {
    kilc::cli::main_entry()
}
