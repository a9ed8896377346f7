fn main() {
    println!("iec-motion-viewer {}", env!("CARGO_PKG_VERSION"));
}
