"""MAVProxy driven non-interactively through stdin, for the tests that use it as a real GCS."""

import asyncio


class Proxy:
    """mavproxy.py as a subprocess: write commands, wait for output lines."""

    def __init__(self, proc):
        self.proc = proc
        self.lines: list[str] = []
        self._reader = asyncio.get_running_loop().create_task(self._read())

    async def _read(self):
        while True:
            raw = await self.proc.stdout.readline()
            if not raw:
                return
            self.lines.append(raw.decode(errors="replace").rstrip())

    async def cmd(self, text):
        self.proc.stdin.write((text + "\n").encode())
        await self.proc.stdin.drain()

    async def expect(self, needle, timeout=15.0, start=0):
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        i = start
        while True:
            while i < len(self.lines):
                if needle in self.lines[i]:
                    return self.lines[i]
                i += 1
            if loop.time() > deadline or self._reader.done() and i >= len(self.lines):
                raise AssertionError(f"MAVProxy never printed {needle!r}; output:\n" + "\n".join(self.lines))
            await asyncio.sleep(0.02)

    async def close(self):
        if self.proc.returncode is None:
            try:
                self.proc.stdin.close()  # closing stdin makes MAVProxy exit
                await asyncio.wait_for(self.proc.wait(), 10.0)
            except (asyncio.TimeoutError, BrokenPipeError, ConnectionResetError):
                self.proc.kill()
                await self.proc.wait()
        self._reader.cancel()
