#!/usr/bin/python3
"""A pymodbus (3.0) Modbus TCP or RTU server for the coil_drivers tests: a peer not written here.

Usage: pymodbus_server.py tcp PORT        (PORT 0: pick a free one)
       pymodbus_server.py rtu DEVICE BAUD

Prints "ready PORT" (tcp) or "ready" (rtu) on stdout once serving. Then reads commands on stdin,
one per line, answering one line on stdout, so the test can see what the driver wrote from the
server's side:
  get h|i|c ADDR COUNT      -> "ok v1 v2 ..."
  set h|i|c ADDR v1 v2 ...  -> "ok"
Tables: h holding registers, i input registers, c coils. Addresses are 0-based PDU addresses.

If it cannot start it prints one line "error ..." instead of "ready" and exits 1; a missing module
is named with the Debian package that provides it.
"""
import asyncio
import logging
import sys

# The Debian packages of the modules this peer imports, directly or through pymodbus' server
# (which imports serial and serial_asyncio even for TCP; Debian has those only as Recommends).
DEBIAN_PACKAGES = {"pymodbus": "python3-pymodbus", "serial": "python3-serial",
                   "serial_asyncio": "python3-serial-asyncio"}

try:
    from pymodbus.datastore import (ModbusSequentialDataBlock, ModbusServerContext,
                                    ModbusSlaveContext)
    from pymodbus.server.async_io import ModbusSerialServer, ModbusTcpServer
    from pymodbus.transaction import ModbusRtuFramer, ModbusSocketFramer
except ImportError as e:
    top = (e.name or "").split(".")[0]
    package = DEBIAN_PACKAGES.get(top, "the package that provides " + (top or "it"))
    print("error %s: %s (%s; Debian package: %s)" % (type(e).__name__, e, sys.executable, package),
          flush=True)
    sys.exit(1)

FC = {"h": 3, "i": 4, "c": 1}
SIZE = 1000


def make_context():
    # zero_mode: PDU address N is block index N (pymodbus otherwise shifts by one).
    slave = ModbusSlaveContext(
        di=ModbusSequentialDataBlock(0, [0] * SIZE),
        co=ModbusSequentialDataBlock(0, [0] * SIZE),
        hr=ModbusSequentialDataBlock(0, [0] * SIZE),
        ir=ModbusSequentialDataBlock(0, [0] * SIZE),
        zero_mode=True)
    return ModbusServerContext(slaves=slave, single=True)


def handle(context, line):
    parts = line.split()
    if len(parts) < 3 or parts[1] not in FC:
        return "error bad command"
    slave = context[0]
    fc, addr = FC[parts[1]], int(parts[2])
    if parts[0] == "get":
        return "ok " + " ".join(str(int(v)) for v in slave.getValues(fc, addr, int(parts[3])))
    if parts[0] == "set":
        slave.setValues(fc, addr, [int(v) for v in parts[3:]])
        return "ok"
    return "error bad command"


async def start(context):
    """The server and its serve task (None for RTU), and the "ready" line."""
    if sys.argv[1] == "tcp":
        server = ModbusTcpServer(context, ModbusSocketFramer, address=("127.0.0.1", int(sys.argv[2])),
                                 allow_reuse_address=True)
        task = asyncio.create_task(server.serve_forever())
        await server.serving
        return server, task, "ready %d" % server.server.sockets[0].getsockname()[1]
    server = ModbusSerialServer(context, ModbusRtuFramer, port=sys.argv[2],
                                baudrate=int(sys.argv[3]), timeout=0.005)
    await server.start()
    return server, None, "ready"


async def main():
    logging.basicConfig(level=logging.CRITICAL)
    context = make_context()
    loop = asyncio.get_running_loop()
    try:
        server, task, ready = await start(context)
    except Exception as e:  # the test shows this line: a port in use, a device that is not there
        print("error %s: %s" % (type(e).__name__, e), flush=True)
        sys.exit(1)
    print(ready, flush=True)

    reader = asyncio.StreamReader()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    while True:
        line = await reader.readline()
        if not line:
            break
        print(handle(context, line.decode().strip()), flush=True)
    if task is not None:
        task.cancel()


if __name__ == "__main__":
    asyncio.run(main())
