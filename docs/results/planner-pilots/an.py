import csv,sys,glob
for d in sys.argv[1:]:
    fs=glob.glob(d+'/**/episodes.csv',recursive=True)
    for f in fs:
        rows=list(csv.DictReader(open(f)))
        out=[]
        tot=[0,0]
        for s in sorted({r['seed'] for r in rows}):
            r=[x for x in rows if x['seed']==s and int(x['episode'])>=2]
            sf=sum(x['termination'].startswith('safety') for x in r); tot[0]+=sf; tot[1]+=len(r)
            fsx=[x['episode'] for x in r if x['success']=='true']
            out.append('s%s: safety %.2f first %s n=%d'%(s,sf/len(r),fsx[0] if fsx else '-',len(r)))
        print(f, 'TOTAL safety %.2f'%(tot[0]/max(1,tot[1])), '; '.join(out))
