# A/B of two kestrel binaries on 60 s lockstep flights, in turn: monitor CPU, ticks/s flying and whole.
import subprocess,sys,time,os,glob,json,shutil,statistics
bins=sys.argv[1:3]; pairs=int(sys.argv[3])
tck=os.sysconf('SC_CLK_TCK')
res={b:[] for b in bins}
def one(b,rd):
    shutil.rmtree(rd,ignore_errors=True)
    t0=time.monotonic()
    p=subprocess.Popen([b,'fly','--mode','lockstep','--duration','60','--run-dir',rd],stdout=subprocess.DEVNULL,stderr=subprocess.DEVNULL)
    mon=None; cpu=0
    while p.poll() is None:
        if mon is None:
            for d in glob.glob('/proc/[0-9]*'):
                try: cmd=open(d+'/cmdline').read().split('\0')
                except Exception: continue
                if len(cmd)>2 and cmd[1]=='role' and cmd[2]=='monitor' and rd in ' '.join(cmd): mon=d
        else:
            try:
                f=open(mon+'/stat').read().rsplit(')',1)[1].split(); cpu=(int(f[11])+int(f[12]))/tck
            except Exception: pass
        time.sleep(0.02)
    wall=time.monotonic()-t0
    r=json.load(open(glob.glob(rd+'/*/report.json')[0]));pl=r['plant']
    return dict(monitor_cpu_s=cpu,flying=pl['ticks']/pl['flown_s'],whole=pl['ticks']/wall)
for i in range(pairs):
    for b in (bins if i%2==0 else bins[::-1]):
        res[b].append(one(b,'/tmp/lsp/ab-run'))
for b in bins:
    print(b)
    for k in ('monitor_cpu_s','flying','whole'):
        v=[x[k] for x in res[b]]
        print('  %-14s median %.2f  all %s'%(k,statistics.median(v),' '.join('%.2f'%x for x in v)))
