"""``mwomr keys``: the key file of the authenticated bus (``can.secoc``, hal/can/secoc/keys.py).

* ``mwomr keys generate --out FILE [--nodes N] [--force] [--epoch-file PATH]``: a fresh random key per node and
  direction (mode 0600), and a fresh epoch store beside it (``FILE.epoch``, ``FILE.drvN.epoch``; with
  ``--epoch-file`` the firmware's there too, for a configured ``can.epoch_file``). Nothing else starts an epoch
  store: a missing epoch file is refused at load (issue 22).
* ``mwomr keys provision --node N --key-file FILE --store DIR``: copy node N's two keys into its key store
  (``DIR/keys.toml``, folder mode 0700). For the simulated nodes, DIR is ``<can.node_key_store>/drvN``; for a real
  driver, the store is the driver's own protected storage, written over its service interface, and the key file
  never leaves the firmware host.

Exit status 0, or 2 with one line naming the file and what is wrong (a key file readable by group or others, a
missing key, an existing file without --force).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import CliError
from .args import add_command


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub, "keys", "generate the bus key file, provision a driver node's keys (can.secoc)",
        """Keys of the authenticated CAN FD protocol (can.secoc = true): one AES-128 key per node and direction.
        Exit status 0, or 2 with one line.""")
    ks = p.add_subparsers(dest="keys_command", required=True, metavar="{generate,provision}")
    g = ks.add_parser("generate", help="a fresh key file (mode 0600)")
    g.add_argument("--out", type=Path, required=True, metavar="FILE", help="where to write the key file")
    g.add_argument("--nodes", type=int, default=2, metavar="N", help="driver nodes (default 2)")
    g.add_argument("--force", action="store_true", help="replace an existing key file (re-provision every node)")
    g.add_argument("--epoch-file", type=Path, default=None, metavar="PATH",
                   help="also start the firmware's epoch store here (the can.epoch_file you configure)")
    g.set_defaults(func=run)
    v = ks.add_parser("provision", help="copy node N's keys into its key store")
    v.add_argument("--node", type=int, required=True, metavar="N")
    v.add_argument("--key-file", type=Path, required=True, metavar="FILE", help="the firmware's key file")
    v.add_argument("--store", type=Path, required=True, metavar="DIR",
                   help="the node's key store folder (simulated nodes: <can.node_key_store>/drvN)")
    v.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...hal.can.secoc.keys import KeyFileError, generate_key_file, provision_node

    try:
        if args.keys_command == "generate":
            if args.out.is_dir():
                raise CliError(f"--out {args.out}: is a folder; name the key file")
            if args.epoch_file is not None and not args.epoch_file.parent.is_dir():
                raise CliError(f"--epoch-file {args.epoch_file}: folder {args.epoch_file.parent} does not exist")
            path = generate_key_file(args.out, n_nodes=args.nodes, overwrite=args.force)
            if args.epoch_file is not None:
                from ...hal.can.secoc.freshness import EpochError, EpochStore

                try:
                    EpochStore(args.epoch_file).create(overwrite=True)  # new keys: a fresh store is safe
                except EpochError as exc:
                    raise CliError(str(exc)) from None
            print(f"wrote {path} ({args.nodes} nodes, mode 0600); provision each node: mwomr keys provision "
                  f"--node N --key-file {path} --store DIR")
        else:
            path = provision_node(args.key_file, args.node, args.store)
            print(f"provisioned DRV{args.node}: {path}")
    except KeyFileError as exc:
        raise CliError(str(exc).replace("pass overwrite", "pass --force")) from None
    return 0
