//! The `cardiotwin` command: every job is a subcommand of one binary (see `cardiotwin --help`).

fn main() {
    std::process::exit(cardiotwin::main_with_args(std::env::args_os()));
}
