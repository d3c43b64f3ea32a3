"""``python -m hpf_controller.mavlink KEY_FILE``: write a MAVLink 2 signing key file from a passphrase.

The passphrase is read from standard input (one line) or, on a terminal, asked for
twice without echo. The key is its SHA-256, as MAVProxy's ``signing setup PASSPHRASE``
derives it; the file holds it as 64 hexadecimal digits, created with mode 0600 (an
existing file is never replaced). Exit 0 on success, 2 with one ``error:`` line otherwise.
"""

from __future__ import annotations

import argparse
import getpass
import sys

from .signing import key_from_passphrase, write_key_file


def main(argv: list[str] | None = None) -> int:
    """Write the key file named on the command line; returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m hpf_controller.mavlink", description=__doc__.split("\n\n")[0])
    parser.add_argument("key_file", help="the key file to create (mode 0600), e.g. ~/.config/hpf-nav/mavlink.key")
    args = parser.parse_args(argv)
    try:
        if sys.stdin.isatty():
            passphrase = getpass.getpass("signing passphrase: ")
            if getpass.getpass("again: ") != passphrase:
                raise ValueError("the two passphrases differ")
        else:
            passphrase = sys.stdin.readline().rstrip("\r\n")
        write_key_file(args.key_file, key_from_passphrase(passphrase))
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.key_file} (mode 0600); give MAVProxy the same key with 'signing key PASSPHRASE'")
    return 0


if __name__ == "__main__":
    sys.exit(main())
