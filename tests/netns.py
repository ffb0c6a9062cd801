"""Two hosts on one machine: network namespaces joined by a veth pair (root needed).

Every name carries the test run's pid, so parallel or leftover runs never collide, and
:meth:`Link.remove` deletes only what :meth:`Link.create` made.
"""

import json
import os
import shutil
import subprocess

__all__ = ['LinkUnavailable', 'Link']


class LinkUnavailable(RuntimeError):
    """This machine cannot make the namespaces (no ``ip``, not root, no netns support)."""


def _ip(*args, check=True):
    result = subprocess.run(['ip', *args], capture_output=True, text=True, timeout=30)
    if check and result.returncode != 0:
        raise RuntimeError(f'ip {" ".join(args)}: {result.stderr.strip()}')
    return result


class Link:
    """Namespaces ``a`` and ``b``, veth ``a_dev`` in a (``a_ip``) and ``b_dev`` in b
    (``b_ip``), /24 between them, ``lo`` up in both."""

    def __init__(self, tag=''):
        pid = os.getpid()
        self.a, self.b = f'cndsc-a{tag}-{pid}', f'cndsc-b{tag}-{pid}'
        self.a_dev, self.b_dev = f'cna{tag}{pid}'[:15], f'cnb{tag}{pid}'[:15]
        # The namespaces have their own stacks: these addresses meet nothing else.
        self.a_ip, self.b_ip = '10.231.16.1', '10.231.16.2'
        self._made = []

    def create(self):
        """Make both namespaces and the veth pair; LinkUnavailable (with ip's own error
        line) when the first step is refused, then nothing is left behind."""
        if shutil.which('ip') is None:
            raise LinkUnavailable('no `ip` command (iproute2) on this machine')
        result = _ip('netns', 'add', self.a, check=False)
        if result.returncode != 0:
            raise LinkUnavailable(f'`ip netns add` failed: {result.stderr.strip()}')
        self._made.append(self.a)
        _ip('netns', 'add', self.b)
        self._made.append(self.b)
        _ip('link', 'add', self.a_dev, 'type', 'veth', 'peer', 'name', self.b_dev)
        self._made.append(self.a_dev)  # in the root namespace until it is moved
        for namespace, device, address in ((self.a, self.a_dev, self.a_ip),
                                           (self.b, self.b_dev, self.b_ip)):
            _ip('link', 'set', device, 'netns', namespace)
            _ip('-n', namespace, 'link', 'set', 'lo', 'up')
            _ip('-n', namespace, 'addr', 'add', f'{address}/24', 'dev', device)
            _ip('-n', namespace, 'link', 'set', device, 'up')
        return self

    def remove(self):
        """Delete what :meth:`create` made (deleting a namespace deletes its veth end, and
        so the pair); safe after a partial create and twice."""
        for made in reversed(self._made):
            if made in (self.a, self.b):
                _ip('netns', 'del', made, check=False)
            else:
                _ip('link', 'del', made, check=False)  # fails once it was moved: fine
        self._made.clear()

    def prefix(self, namespace):
        """The launch prefix that runs a command in ``namespace``."""
        return f'ip netns exec {namespace}'

    def packets(self):
        """(received, sent) packets of a's end of the veth."""
        stats = _ip('-n', self.a, '-s', '-j', 'link', 'show', 'dev', self.a_dev).stdout
        link = json.loads(stats)[0]['stats64']
        return link['rx']['packets'], link['tx']['packets']

    def add_netem_delay(self, delay_ms):
        """``tc netem`` delay on b's egress; '' on success, else tc's error line."""
        if shutil.which('tc') is None:
            return 'no `tc` command (iproute2) on this machine'
        result = subprocess.run(['ip', 'netns', 'exec', self.b, 'tc', 'qdisc', 'add', 'dev',
                                 self.b_dev, 'root', 'netem', 'delay', f'{delay_ms}ms'],
                                capture_output=True, text=True, timeout=30)
        return '' if result.returncode == 0 else (result.stderr.strip().splitlines()
                                                  or ['tc failed'])[0]

    def remove_netem(self):
        subprocess.run(['ip', 'netns', 'exec', self.b, 'tc', 'qdisc', 'del', 'dev',
                        self.b_dev, 'root'], capture_output=True, timeout=30)
