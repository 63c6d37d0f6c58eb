fn main() {
    println!("cargo:rerun-if-changed=dbc/beacon_dr.dbc");
}
