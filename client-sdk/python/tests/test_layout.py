"""The ctypes mirrors have the Rust layout: every size, alignment, field name, offset and size."""

import ctypes

import leash.contract as contract


def test_every_struct_matches_the_rust_layout(rust_layout):
    assert set(rust_layout) == {
        "VehicleState",
        "NominalCommand",
        "FilteredCommand",
        "LatencySummary",
        "Diagnostics",
    }
    for name, rust in rust_layout.items():
        py = getattr(contract, name)  # the same type names as the Rust structs
        assert ctypes.sizeof(py) == rust["size"], name
        assert ctypes.alignment(py) == rust["align"], name
        fields = [f[0] for f in py._fields_]
        assert fields == [f["name"] for f in rust["fields"]], name
        for f in rust["fields"]:
            descriptor = getattr(py, f["name"])
            assert (descriptor.offset, descriptor.size) == (f["offset"], f["size"]), (name, f)


def test_pinned_sizes_and_type_names():
    # The same figures the Rust layout test pins (client-sdk/tests/layout.rs).
    assert ctypes.sizeof(contract.VehicleState) == 168
    assert ctypes.sizeof(contract.FilteredCommand) == 184
    assert ctypes.sizeof(contract.Diagnostics) == 456
    assert contract.VehicleState.type_name() == "leash::VehicleState::v3"
    assert contract.VehicleState().contract_version == contract.CONTRACT_VERSION
