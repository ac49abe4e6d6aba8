fn main() {
    std::process::exit(graspline::main_with_args(std::env::args_os()));
}
