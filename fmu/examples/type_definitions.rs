//! Prints the `<UnitDefinitions>` and `<TypeDefinitions>` XML that `scripts/fmu/build.sh`
//! inserts into the bundled modelDescription.xml (cargo-fmi 0.3 writes neither).

fn main() {
    println!("{}", rig_plant::vars::type_definitions_xml());
}
