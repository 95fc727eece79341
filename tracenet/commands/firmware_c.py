"""tracenet firmware-c --out DIR: the drive controller's C, generated from the DBC."""
HELP = "write the drive controller's C (cantools-generated codec + E2E/fail-safe module) to a folder"
DESCRIPTION = (
    "Generate C from firmware_bridge/tracenet.dbc with cantools generate_c_source --use-round "
    "(tracenet.h/.c), the E2E table (tracenet_protocol.h/.c) and copy the hand-written E2E check, "
    "receive validation and 200 ms stop rule (tracenet_e2e, tracenet_rx, tracenet_failsafe). "
    "Compiles with gcc -std=c99 -Wall -Wextra -Werror.")


def add_arguments(p):
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")


def run(args) -> int:
    from firmware_bridge.c_codegen import write_firmware_c

    written = write_firmware_c(args.out, echo=print)
    print(f"wrote {len(written)} files to {args.out}")
    return 0
